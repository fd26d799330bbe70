//! The fleet manifest: the example validates, bad fields are named, and the settings and the
//! access-control policy derived from it are what docs/src/guide/lan.md says.

use interfaces::config::ConfigError;
use interfaces::manifest::{Identity, Manifest, Topology};
use interfaces::Component;
use std::path::{Path, PathBuf};

fn scenarios() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

/// The example manifest with `edit` applied, written next to it (so that its relative paths
/// hold), read back.
fn with(name: &str, edit: impl Fn(String) -> String) -> Result<Manifest, ConfigError> {
    let text = std::fs::read_to_string(scenarios().join("lab.toml")).unwrap();
    let p = scenarios().join(format!(".test-{}-{name}.toml", std::process::id()));
    std::fs::write(&p, edit(text)).unwrap();
    let m = Manifest::from_file(&p);
    let _ = std::fs::remove_file(&p);
    m
}

fn fields(e: &ConfigError) -> Vec<String> {
    e.fields().into_iter().map(str::to_owned).collect()
}

#[test]
fn the_example_manifest_validates() {
    let m = Manifest::from_file(scenarios().join("lab.toml")).unwrap();
    assert_eq!(m.hosts.len(), 5);
    assert_eq!(m.components().len(), 10);
    assert_eq!(m.zenoh.topology, Topology::Router);
    assert!(m.security.enabled);
    assert_eq!(m.router_endpoint(false), "tls/192.168.50.1:7447");
    assert_eq!(m.router_endpoint(true), "tls/127.0.0.1:7447");
    // A CN per component and per host.
    let cns: Vec<String> = m
        .identities()
        .iter()
        .map(|(i, _)| i.common_name())
        .collect();
    for cn in [
        "fleet-ground",
        "fleet-robot3",
        "controller-3",
        "robot-bridge-3",
        "camera-localizer-0",
        "recorder-0",
    ] {
        assert!(cns.contains(&cn.to_owned()), "{cn} in {cns:?}");
    }
}

#[test]
fn bad_fields_are_named() {
    let e = with("robot", |t| t.replace("robot = 3 }", "robot = 7 }")).unwrap_err();
    let f = fields(&e);
    assert!(
        f.contains(&"hosts[3].components[1].robot".to_owned()),
        "{e}"
    );
    // Robot 3's controller is then missing.
    assert!(
        e.to_string().contains("no host runs robot 3's controller"),
        "{e}"
    );
    let e = with("ground", |t| {
        t.replace("ground = \"ground\"", "ground = \"tower\"")
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["ground"], "{e}");
    let e = with("peers", |t| {
        t.replace("topology = \"router\"", "topology = \"peers\"")
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["security.enabled"], "{e}");
    // Scouting with security on: refused, with the reason.
    let e = with("scouting", |t| {
        t.replace("scouting = false", "scouting = true")
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["zenoh.scouting"], "{e}");
    assert!(
        e.to_string()
            .contains("past the router's access-control policy"),
        "{e}"
    );
    let e = with("operator", |t| {
        t.replace("enabled = true", "enabled = true\noperators = [\"a/b\"]")
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["security.operators[0]"], "{e}");
    let e = with("dup", |t| {
        t.replace("name = \"robot4\"", "name = \"robot3\"")
    })
    .unwrap_err();
    assert!(fields(&e).contains(&"hosts[4].name".to_owned()), "{e}");
    let e = with("addr", |t| t.replace("192.168.50.12\"", "192.168.50.300\"")).unwrap_err();
    assert!(e.to_string().contains("address"), "{e}");
    let e = with("unknown", |t| t.replace("rrd = true", "rdd = true")).unwrap_err();
    assert!(e.to_string().contains("rdd"), "{e}");
    let e = with("kind", |t| {
        t.replace("kind = \"recorder\"", "kind = \"logger\"")
    })
    .unwrap_err();
    assert!(e.to_string().contains("logger"), "{e}");
    let e = with("camera", |t| {
        t.replace("source = \"sim\"", "source = \"device\"")
    })
    .unwrap_err();
    let f = fields(&e);
    assert!(
        f.contains(&"hosts[0].components[0].config".to_owned())
            && f.contains(&"hosts[0].components[0].device".to_owned()),
        "{e}"
    );
}

#[test]
fn clients_connect_to_the_router_and_the_launcher_is_it() {
    let m = with("plain", |t| t.replace("enabled = true", "enabled = false")).unwrap();
    let c3 = Identity {
        component: Component::Controller,
        system: "3".into(),
    };
    let s = m.net_settings(&c3, false, 0).unwrap();
    assert_eq!(s.mode, "client");
    assert_eq!(s.connect, vec!["tcp/192.168.50.1:7447".to_owned()]);
    assert!(s.listen.is_empty());
    let r = m.launcher_settings(false, 0).unwrap();
    assert_eq!(r.mode, "router");
    assert_eq!(r.listen, vec!["tcp/192.168.50.1:7447".to_owned()]);
    // Without security there is no policy.
    assert!(!r.config_pairs().iter().any(|(k, _)| k == "access_control"));
    // An identity the manifest does not have is refused by name.
    let c9 = Identity {
        component: Component::Controller,
        system: "9".into(),
    };
    assert!(m
        .net_settings(&c9, false, 0)
        .unwrap_err()
        .contains("robot 9's controller"));
}

#[test]
fn peers_listen_on_ports_of_their_own_and_connect_to_all_others() {
    let m = with("peers-plain", |t| {
        t.replace("topology = \"router\"", "topology = \"peers\"")
            .replace("enabled = true", "enabled = false")
    })
    .unwrap();
    let eps = m.endpoints(true);
    assert_eq!(eps.len(), 11);
    let mut ports: Vec<&str> = eps.iter().map(|(_, e)| e.as_str()).collect();
    ports.sort();
    ports.dedup();
    assert_eq!(
        ports.len(),
        11,
        "every listener has its own port on one machine"
    );
    let b2 = Identity {
        component: Component::RobotBridge,
        system: "2".into(),
    };
    let s = m.net_settings(&b2, false, 0).unwrap();
    assert_eq!(s.mode, "peer");
    assert_eq!(s.listen.len(), 1);
    assert!(s.listen[0].starts_with("tcp/192.168.50.12:"));
    assert_eq!(s.connect.len(), 10);
    assert!(!s.connect.contains(&s.listen[0]));
}

/// Whether the policy lets `cn` do `message` on `key` in `flow` (allow rules only, as the
/// generated policy has; key expressions matched with Zenoh's `*` and `**`).
fn allowed(acl: &serde_json::Value, cn: &str, flow: &str, message: &str, key: &str) -> bool {
    let subject = acl["subjects"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["cert_common_names"][0] == cn)
        .map(|s| s["id"].as_str().unwrap().to_owned());
    let Some(subject) = subject else {
        return false;
    };
    let rules: Vec<&str> = acl["policies"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| {
            p["subjects"]
                .as_array()
                .unwrap()
                .iter()
                .any(|s| s == &subject)
        })
        .flat_map(|p| {
            p["rules"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r.as_str().unwrap())
        })
        .collect();
    acl["rules"].as_array().unwrap().iter().any(|r| {
        rules.contains(&r["id"].as_str().unwrap())
            && r["permission"] == "allow"
            && r["flows"].as_array().unwrap().iter().any(|f| f == flow)
            && r["messages"]
                .as_array()
                .unwrap()
                .iter()
                .any(|m| m == message)
            && r["key_exprs"]
                .as_array()
                .unwrap()
                .iter()
                .any(|k| includes(k.as_str().unwrap(), key))
    })
}

/// Whether key expression `pattern` includes the concrete key `key` (`*` one chunk, `**` any).
fn includes(pattern: &str, key: &str) -> bool {
    fn go(p: &[&str], k: &[&str]) -> bool {
        match (p.first(), k.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&p[1..], k) || (!k.is_empty() && go(p, &k[1..])),
            (Some(a), Some(b)) => (*a == "*" || a == b) && go(&p[1..], &k[1..]),
            _ => false,
        }
    }
    let p: Vec<&str> = pattern.split('/').collect();
    let k: Vec<&str> = key.split('/').collect();
    go(&p, &k)
}

#[test]
fn the_policy_gives_each_role_only_its_own_keys() {
    let m = Manifest::from_file(scenarios().join("lab.toml")).unwrap();
    let acl = m.access_control();
    assert_eq!(acl["default_permission"], "deny");
    let put = |cn: &str, key: &str| allowed(&acl, cn, "ingress", "put", key);
    let sub = |cn: &str, key: &str| allowed(&acl, cn, "ingress", "declare_subscriber", key);
    // Robot 2's controller: its own cmd, plan, state, trace and telemetry, nothing else.
    for s in [
        "cmd",
        "plan",
        "state",
        "trace",
        "telemetry/heartbeat/controller",
        "telemetry/status/controller",
    ] {
        assert!(put("controller-2", &format!("adrfc/robot/2/{s}")), "{s}");
        assert!(!put("controller-2", &format!("adrfc/robot/1/{s}")), "{s}");
    }
    // Its telemetry keys name it: it cannot beat as robot 2's bridge.
    assert!(!put(
        "controller-2",
        "adrfc/robot/2/telemetry/heartbeat/robot-bridge"
    ));
    assert!(put(
        "robot-bridge-2",
        "adrfc/robot/2/telemetry/heartbeat/robot-bridge"
    ));
    assert!(!put(
        "robot-bridge-2",
        "adrfc/robot/2/telemetry/state/controller"
    ));
    assert!(!put(
        "camera-localizer-0",
        "adrfc/robot/0/telemetry/heartbeat/recorder"
    ));
    assert!(!put("controller-2", "adrfc/robot/2/pose"));
    assert!(!put("controller-2", "adrfc/fleet/order/controller-2/arm"));
    // It reads its pose and its neighbours' plans (1 and 3 in the line 1-2-3-4), not 4's.
    assert!(sub("controller-2", "adrfc/robot/2/pose"));
    assert!(sub("controller-2", "adrfc/robot/1/plan") && sub("controller-2", "adrfc/robot/3/plan"));
    assert!(!sub("controller-2", "adrfc/robot/4/plan"));
    assert!(!sub("controller-2", "adrfc/robot/*/plan"));
    // Robot 2's bridge reads only robot 2's cmd (and the fleet's orders).
    assert!(sub("robot-bridge-2", "adrfc/robot/2/cmd"));
    assert!(!sub("robot-bridge-2", "adrfc/robot/1/cmd"));
    assert!(!sub("robot-bridge-2", "adrfc/robot/2/plan"));
    assert!(!put("robot-bridge-2", "adrfc/robot/2/cmd"));
    assert!(sub("robot-bridge-2", "adrfc/fleet/order/**"));
    assert!(!put(
        "robot-bridge-2",
        "adrfc/fleet/order/robot-bridge-2/release"
    ));
    // Its safety filter reads the camera's frame of every pose, which it cannot publish.
    assert!(sub("controller-2", "adrfc/robot/0/poses"));
    assert!(!put("controller-2", "adrfc/robot/0/poses"));
    // The camera alone publishes poses, and their frames.
    assert!(put("camera-localizer-0", "adrfc/robot/3/pose"));
    assert!(put("camera-localizer-0", "adrfc/robot/0/poses"));
    for cn in [
        "controller-3",
        "robot-bridge-3",
        "recorder-0",
        "fleet-ground",
    ] {
        assert!(!put(cn, "adrfc/robot/0/poses"), "{cn}");
    }
    for cn in [
        "controller-3",
        "robot-bridge-3",
        "recorder-0",
        "fleet-ground",
        "fleet-robot3",
    ] {
        assert!(!put(cn, "adrfc/robot/3/pose"), "{cn}");
    }
    // The recorder reads everything.
    assert!(sub("recorder-0", "adrfc/**"));
    // Orders by role, each issuer under its own name only: the ground host's identity gives
    // every order, a robot host's may engage the e-stop and disarm only.
    for o in ["engage", "release", "arm", "disarm", "start"] {
        assert!(
            put(
                "fleet-ground",
                &format!("adrfc/fleet/order/fleet-ground/{o}")
            ),
            "{o}"
        );
        let stops = o == "engage" || o == "disarm";
        assert_eq!(
            put(
                "fleet-robot1",
                &format!("adrfc/fleet/order/fleet-robot1/{o}")
            ),
            stops,
            "{o}"
        );
        assert!(
            !put(
                "fleet-robot1",
                &format!("adrfc/fleet/order/fleet-ground/{o}")
            ),
            "{o}"
        );
        assert!(
            !put(
                "fleet-ground",
                &format!("adrfc/fleet/order/fleet-robot1/{o}")
            ),
            "{o}"
        );
    }
    // Only the launcher (the ground's identity) beats as system 0's fleet component.
    assert!(put(
        "fleet-ground",
        "adrfc/robot/0/telemetry/heartbeat/fleet"
    ));
    assert!(!put(
        "fleet-robot1",
        "adrfc/robot/0/telemetry/heartbeat/fleet"
    ));
    assert!(!put(
        "fleet-ground",
        "adrfc/robot/0/telemetry/heartbeat/camera-localizer"
    ));
    // The camera reads the start signal; nobody else publishes it.
    assert!(sub("camera-localizer-0", "adrfc/fleet/order/*/start"));
    assert!(!sub("fleet-robot1", "adrfc/robot/1/plan"));
    // A common name the manifest does not know gets nothing.
    assert!(!put("intruder-0", "adrfc/robot/1/cmd"));
    assert!(!sub("intruder-0", "adrfc/robot/1/plan"));
}

#[test]
fn security_checks_the_certificate_before_any_settings() {
    let m = Manifest::from_file(scenarios().join("lab.toml")).unwrap();
    // The example's certs folder is not made in the repository: the refusal names the file.
    let m = Manifest {
        security: interfaces::manifest::Security {
            enabled: true,
            certs: Path::new("/nonexistent-certs").to_path_buf(),
            ..interfaces::manifest::Security::default()
        },
        ..m
    };
    let b1 = Identity {
        component: Component::RobotBridge,
        system: "1".into(),
    };
    let e = m.net_settings(&b1, false, 0).unwrap_err();
    assert!(
        e.contains("refusing to start robot 1's bridge")
            && e.contains("/nonexistent-certs/robot1/ca.pem"),
        "{e}"
    );
}

#[test]
fn real_hardware_needs_real_time_and_the_recorder_stays_on_the_ground() {
    let e = with("serial", |t| {
        t.replace("clock = \"realtime\"", "clock = \"stepped\"")
            .replace(
                "{ kind = \"robot-bridge\", robot = 2 }",
                "{ kind = \"robot-bridge\", robot = 2, serial = \"/dev/kobuki\" }",
            )
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["hosts[2].components[0].serial"], "{e}");
    let e = with("recorder", |t| {
        t.replace("    { kind = \"recorder\", rrd = true },\n", "")
            .replace(
                "{ kind = \"controller\", robot = 1 },",
                "{ kind = \"controller\", robot = 1 },\n    { kind = \"recorder\" },",
            )
    })
    .unwrap_err();
    assert_eq!(fields(&e), vec!["hosts[1].components[2]"], "{e}");
    // A camera config is read from the manifest's folder, like every file it names.
    let m = with("camera-path", |t| {
        t.replace(
            "{ kind = \"camera-localizer\", source = \"sim\" }",
            "{ kind = \"camera-localizer\", source = \"rendered\", config = \"camera/paper.toml\" }",
        )
    })
    .unwrap();
    let (_, c) = m.components()[0];
    match c {
        interfaces::manifest::ComponentSpec::CameraLocalizer {
            config: Some(p), ..
        } => {
            assert!(p.exists(), "{}", p.display())
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_ros2_face_is_the_recorders_alone_and_operators_read_it() {
    let m = with("ros2", |t| {
        t.replace("[mavlink]", "[ros2]\ndomain_id = 7\n\n[mavlink]")
            .replace("# operators = [\"alice\"]", "operators = [\"alice\"]")
    })
    .unwrap();
    assert_eq!(m.ros2.as_ref().map(|r| r.domain_id), Some(7));
    let acl = m.access_control();
    let put = |cn: &str, key: &str| allowed(&acl, cn, "ingress", "put", key);
    let sub = |cn: &str, key: &str| allowed(&acl, cn, "ingress", "declare_subscriber", key);
    let token = |cn: &str, key: &str| allowed(&acl, cn, "ingress", "liveliness_token", key);
    let pose = "7/robot1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    let cmd_vel = "7/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";
    let node = "@ros2_lv/7/aaaa/0/0/NN/%/%/adrfc";
    assert!(put("recorder-0", pose));
    assert!(token("recorder-0", node));
    // Nobody else, operators included, may put on the domain or pose as the face's node.
    for cn in [
        "controller-1",
        "robot-bridge-1",
        "camera-localizer-0",
        "fleet-ground",
        "fleet-robot1",
        "operator-alice",
        "intruder-0",
    ] {
        assert!(!put(cn, pose), "{cn}");
        assert!(!put(cn, cmd_vel), "{cn}");
    }
    for cn in [
        "controller-1",
        "robot-bridge-1",
        "camera-localizer-0",
        "fleet-ground",
        "operator-alice",
    ] {
        assert!(!token(cn, node), "{cn}");
    }
    // No component of the stack subscribes to a ROS 2 key: no ROS 2 input reaches a base.
    for cn in [
        "controller-1",
        "robot-bridge-1",
        "camera-localizer-0",
        "fleet-ground",
    ] {
        assert!(!sub(cn, cmd_vel), "{cn}");
        assert!(!sub(cn, pose), "{cn}");
    }
    // ROS 2 tools hold an operator's certificate: they read the face and watch its graph.
    assert!(sub("operator-alice", pose));
    assert!(allowed(
        &acl,
        "operator-alice",
        "ingress",
        "declare_liveliness_subscriber",
        node
    ));
    assert!(allowed(
        &acl,
        "operator-alice",
        "egress",
        "liveliness_token",
        node
    ));
    assert!(allowed(&acl, "operator-alice", "egress", "put", pose));
    // Another domain is nobody's.
    assert!(!put("recorder-0", "8/robot1/pose/x/y"));
    assert!(!sub("operator-alice", "8/robot1/pose/x/y"));
}

#[test]
fn a_bad_ros2_section_is_named() {
    let e = with("ros2bad", |t| {
        t.replace(
            "[mavlink]",
            "[ros2]\ndomain_id = 300\nprefix = \"9r\"\n\n[mavlink]",
        )
    })
    .unwrap_err();
    let f = fields(&e);
    assert!(f.contains(&"ros2.domain_id".to_owned()), "{f:?}");
    assert!(f.contains(&"ros2.prefix".to_owned()), "{f:?}");
}

#[test]
fn a_namespace_under_the_ros2_keys_is_refused() {
    // Its keys would be the domain's: the recorder's grant to put there would cover orders.
    let e = with("ros2ns", |t| {
        t.replace("[mavlink]", "[ros2]\ndomain_id = 5\n\n[mavlink]")
            .replace("namespace = \"adrfc\"", "namespace = \"5\"")
    })
    .unwrap_err();
    assert!(fields(&e).contains(&"namespace".to_owned()), "{e}");
}

#[test]
fn the_recorders_views_come_from_its_entry_and_the_command_line_wins() {
    let entry = r#"{ kind = "recorder", rrd = true, web = "0.0.0.0:9090", web_memory_mb = 256, foxglove = "0.0.0.0:8765", foxglove_image_hz = 0.5 }"#;
    let m = with("views", |t| {
        t.replace(r#"{ kind = "recorder", rrd = true }"#, entry)
    })
    .unwrap();
    let views = m
        .components()
        .into_iter()
        .find_map(|(_, c)| c.recorder_views())
        .expect("the recorder's entry");
    assert_eq!(views.web, Some("0.0.0.0:9090".parse().unwrap()));
    assert_eq!(views.web_memory_mb, Some(256));
    assert_eq!(views.foxglove, Some("0.0.0.0:8765".parse().unwrap()));
    assert_eq!(views.foxglove_image_hz, Some(0.5));
    assert_eq!(views.foxglove_backlog, None);
    // `fleet up --web 127.0.0.1:9999` over the manifest; what it leaves out is the entry's.
    let cli = interfaces::launch::ViewArgs {
        web: Some("127.0.0.1:9999".parse().unwrap()),
        ..Default::default()
    };
    let merged = cli.or(views);
    assert_eq!(merged.web, cli.web);
    assert_eq!(merged.web_memory_mb, Some(256));
    assert_eq!(merged.foxglove, views.foxglove);
    // And the recorder is told all of it.
    let argv = merged.argv().join(" ");
    assert!(argv.contains("--web 127.0.0.1:9999"), "{argv}");
    assert!(argv.contains("--web-memory-mb 256"), "{argv}");
    assert!(argv.contains("--foxglove-image-hz 0.5"), "{argv}");

    let bad = r#"{ kind = "recorder", foxglove = "127.0.0.1:8765", foxglove_backlog = 0, foxglove_image_hz = -1.0, web_viewer_memory_mb = 8 }"#;
    let e = with("bad-views", |t| {
        t.replace(r#"{ kind = "recorder", rrd = true }"#, bad)
    })
    .unwrap_err();
    let f = fields(&e);
    for name in [
        "foxglove_backlog",
        "foxglove_image_hz",
        "web_viewer_memory_mb",
    ] {
        assert!(
            f.iter().any(|x| x.ends_with(&format!("].{name}"))),
            "{name} in {f:?}"
        );
    }
}
