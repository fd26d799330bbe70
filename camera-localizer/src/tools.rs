//! The AprilTag commands: `run` (publishes over Zenoh), `locate`, `calibrate`, `render`, `bench`.

use super::{Command, SourceArgs};
use anyhow::Context as _;
use camera_localizer::calibrate::calibrate;
use camera_localizer::config::{CameraConfig, Loaded};
use camera_localizer::detect::TagDetector;
use camera_localizer::frame::{Frame, FrameError, Gray};
use camera_localizer::pipeline::{ImageClock, Pipeline};
use camera_localizer::render::{render, Look};
use camera_localizer::rendered::scene;
use interfaces::cli::NetArgs;
use interfaces::codec;
use interfaces::keys::Stream;
use interfaces::telemetry::{counters, ComponentState, Sequences, Telemetry};
use interfaces::RobotId;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use zenoh::Wait;

pub fn run(c: Command) -> anyhow::Result<()> {
    match c {
        Command::Run {
            config,
            source,
            rate,
            net,
        } => serve(&config, &source, rate, &net),
        Command::Locate {
            config,
            source,
            fps,
        } => locate(&config, &source, fps),
        Command::Calibrate {
            config,
            frames,
            out,
            floor,
        } => calibrate_cmd(&config, &frames, out, floor),
        Command::Render {
            config,
            pose,
            out,
            seed,
        } => render_cmd(&config, &pose, &out, seed),
        Command::Bench { config, frames } => bench(&config, frames),
        Command::Sim { .. } => anyhow::bail!("sim is run by main"),
    }
}

fn pipeline(config: &Path) -> anyhow::Result<(Loaded, Pipeline)> {
    let loaded = CameraConfig::load(config)?;
    let e = loaded.extrinsics()?;
    let det = camera_localizer::detect::for_camera(&loaded.config.detector, &loaded.intrinsics)
        .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
    let p = Pipeline::new(&loaded, e, Box::new(det));
    Ok((loaded, p))
}

fn frame_name(f: &Frame) -> String {
    f.file.as_ref().map_or_else(
        || format!("frame {}", f.number),
        |p| p.display().to_string(),
    )
}

/// Why a frame cannot go through the pipeline: its size is not the intrinsics'.
fn wrong_size(f: &Frame, k: &camera_localizer::model::Intrinsics) -> Option<String> {
    let (w, h) = (f.image.width, f.image.height);
    ((w, h) != (k.width, k.height)).then(|| {
        format!(
            "{}: {w} x {h} pixels, but the intrinsics are for {} x {}",
            frame_name(f),
            k.width,
            k.height
        )
    })
}

/// The capture time of frame `number` for the jump check: `number / rate`, else the stamp of a
/// live source, else unknown.
fn frame_time(f: &Frame, rate: Option<f64>, live: bool) -> Option<f64> {
    match rate.filter(|r| r.is_finite() && *r > 0.0) {
        Some(r) => Some(f.number as f64 / r),
        None => live.then(|| f.stamp.as_secs()),
    }
}

/// `locate`: one JSON line per frame.
fn locate(config: &Path, source: &SourceArgs, fps: Option<f64>) -> anyhow::Result<()> {
    let (loaded, mut pipe) = pipeline(config)?;
    let mut src = source.open()?;
    let mut failed = 0;
    let mut out = std::io::stdout().lock();
    while let Some(f) = src.next_frame() {
        let f = match f {
            Ok(f) => f,
            Err(e) => {
                tracing::info!("{e}");
                failed += 1;
                continue;
            }
        };
        if let Some(why) = wrong_size(&f, &loaded.intrinsics) {
            tracing::info!("{why}");
            failed += 1;
            continue;
        }
        let o = pipe.process(frame_time(&f, fps, source.device.is_some()), &f.image);
        let line = serde_json::json!({
            "frame": f.number,
            "file": f.file.as_ref().map(|p| p.display().to_string()),
            "robots": o.poses.iter().map(|p| serde_json::json!({
                "id": p.robot, "x": p.x, "y": p.y, "theta": p.theta, "quality": p.quality,
            })).collect::<Vec<_>>(),
            "findings": o.findings,
            "tags": o.detections.iter().map(|d| serde_json::json!({
                "id": d.id, "hamming": d.hamming, "margin": d.margin,
                "floor": pipe.is_floor_tag(d.id),
            })).collect::<Vec<_>>(),
        });
        use std::io::Write as _;
        if writeln!(out, "{line}").is_err() {
            // stdout closed (a pipe into `head`): nothing more to say.
            return Ok(());
        }
    }
    if failed > 0 {
        anyhow::bail!("{failed} frame(s) could not be read or had the wrong size (see above)");
    }
    Ok(())
}

fn calibrate_cmd(
    config: &Path,
    frames: &[PathBuf],
    out: Option<PathBuf>,
    floor: Option<PathBuf>,
) -> anyhow::Result<()> {
    let mut loaded = CameraConfig::load(config)?;
    if let Some(f) = floor {
        loaded.floor = camera_localizer::config::Floor::from_file(&f)?;
    }
    let mut det = camera_localizer::detect::for_camera(&loaded.config.detector, &loaded.intrinsics)
        .map_err(anyhow::Error::msg)?;
    let files = camera_localizer::frame::expand(frames)?;
    let mut dets = Vec::new();
    for f in &files {
        let g = camera_localizer::frame::read_image(f)?;
        let k = &loaded.intrinsics;
        if (g.width, g.height) != (k.width, k.height) {
            anyhow::bail!(
                "{}: {} x {} pixels, but the intrinsics are for {} x {}",
                f.display(),
                g.width,
                g.height,
                k.width,
                k.height
            );
        }
        let d = det.detect(&g);
        let floor: Vec<u32> = d
            .iter()
            .filter(|x| loaded.floor.tags.iter().any(|t| t.id == x.id))
            .map(|x| x.id)
            .collect();
        tracing::info!("{}: floor tags {floor:?}", f.display());
        dets.push(d);
    }
    let cal = calibrate(
        &loaded.intrinsics,
        &loaded.floor,
        &dets,
        loaded.config.max_reprojection_px,
    )
    .with_context(|| format!("calibrating {}", config.display()))?;
    node::outln!("tag   seen   rms (px)   max (px)");
    for t in &cal.tags {
        node::outln!(
            "{:>3}  {:>5}  {:>9.3}  {:>9.3}",
            t.id,
            t.seen,
            t.rms_px,
            t.max_px
        );
    }
    let p = cal.camera_position;
    node::outln!(
        "camera at ({:.3}, {:.3}, {:.3}) m; RMS over every corner {:.3} px",
        p[0],
        p[1],
        p[2],
        cal.rms_px
    );
    let path = out.unwrap_or_else(|| loaded.extrinsics_path());
    let text = format!(
        "# The camera's pose over the floor, written by `camera-localizer calibrate` from {} frame(s).\n# X_camera = rotation * X_world + translation (metres; world z up, camera x right, y down).\n{}",
        files.len(),
        toml::to_string(&cal)?
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    node::outln!("wrote {}", path.display());
    Ok(())
}

/// `ID:X,Y,THETA`
fn parse_pose(s: &str) -> anyhow::Result<(u16, [f64; 3])> {
    let bad = || anyhow::anyhow!("--pose {s}: expected ID:X,Y,THETA, e.g. 1:0.5,-0.2,1.57");
    let (id, rest) = s.split_once(':').ok_or_else(bad)?;
    let v: Vec<f64> = rest
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    match (id.trim().parse::<u16>(), v.as_slice()) {
        (Ok(id), [x, y, t]) if v.iter().all(|x| x.is_finite()) => Ok((id, [*x, *y, *t])),
        _ => Err(bad()),
    }
}

fn write_image(g: &Gray, out: &Path) -> anyhow::Result<()> {
    let bytes = if out.extension().is_some_and(|e| e == "pgm") {
        let mut b = format!("P5\n{} {}\n255\n", g.width, g.height).into_bytes();
        b.extend(&g.data);
        b
    } else {
        g.to_png().map_err(anyhow::Error::msg)?
    };
    std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))
}

fn render_cmd(config: &Path, poses: &[String], out: &Path, seed: u64) -> anyhow::Result<()> {
    let loaded = CameraConfig::load(config)?;
    let mount = loaded.mount()?;
    let poses: Vec<(u16, [f64; 3])> = poses
        .iter()
        .map(|p| parse_pose(p))
        .collect::<Result<_, _>>()?;
    for (id, _) in &poses {
        if !loaded.config.robots.iter().any(|r| r.id == *id) {
            anyhow::bail!(
                "--pose {id}:...: {} has no [[robot]] with id {id}",
                config.display()
            );
        }
    }
    let s = scene(&loaded.floor, &loaded.config.robots, &poses);
    let g = render(&loaded.intrinsics, &mount, &s, &loaded.config.look, seed)
        .map_err(anyhow::Error::msg)?;
    write_image(&g, out)
}

/// Robots placed where the image shows them: under the points at 30 % and 70 % of the image.
fn bench_poses(loaded: &Loaded, frame: u32) -> anyhow::Result<Vec<(u16, [f64; 3])>> {
    let k = &loaded.intrinsics;
    let mount = loaded.mount()?;
    let spots = [(0.3, 0.3), (0.7, 0.3), (0.7, 0.7), (0.3, 0.7)];
    if loaded.config.robots.len() < 4 {
        anyhow::bail!("bench needs 4 [[robot]] tags in the config");
    }
    loaded.config.robots[..4]
        .iter()
        .zip(spots)
        .enumerate()
        .map(|(i, (r, (fx, fy)))| {
            let px = [fx * f64::from(k.width), fy * f64::from(k.height)];
            let [x, y] = mount
                .on_plane(k, px, r.height)
                .ok_or_else(|| anyhow::anyhow!("the mount does not see the floor"))?;
            let theta = interfaces::angle::wrap(0.37 * f64::from(frame) + 1.6 * i as f64);
            Ok((r.id, [x, y, theta]))
        })
        .collect()
}

fn bench(config: &Path, frames: u32) -> anyhow::Result<()> {
    let loaded = CameraConfig::load(config)?;
    let mount = loaded.mount()?;
    let k = loaded.intrinsics.clone();
    // Noise in grey levels of 255 (standard deviation): 3 is a sensor at a normal exposure,
    // 6 a dim scene at high gain.
    let look = |noise: f64, blur_px: f64| Look {
        noise,
        blur_px,
        ..loaded.config.look.clone()
    };
    let cases = [
        ("clean", look(0.0, 0.5)),
        ("noisy (sd 3)", look(3.0, 0.8)),
        ("very noisy (sd 6)", look(6.0, 1.0)),
    ];
    node::outln!(
        "{} x {}, {} floor tags, 4 robots, detector decimation {} on {} thread(s), {frames} frames per case",
        k.width,
        k.height,
        loaded.floor.tags.len(),
        loaded.config.detector.decimation,
        loaded.config.detector.threads
    );
    node::outln!("| case | ms/frame mean | p50 | p99 | robots found | worst position (mm) | worst heading (deg) |");
    node::outln!("|---|---|---|---|---|---|---|");
    for (name, look) in cases {
        let det = camera_localizer::detect::for_camera(&loaded.config.detector, &k)
            .map_err(anyhow::Error::msg)?;
        // The mount itself: the bench times the pipeline, not the calibration.
        let mut pipe = Pipeline::new(&loaded, mount.clone(), Box::new(det));
        let (mut times, mut found, mut worst_p, mut worst_a) = (Vec::new(), 0usize, 0.0f64, 0.0f64);
        for f in 0..frames {
            let poses = bench_poses(&loaded, f)?;
            let s = scene(&loaded.floor, &loaded.config.robots, &poses);
            let g = render(&k, &mount, &s, &look, u64::from(f)).map_err(anyhow::Error::msg)?;
            // The robots are placed anew each frame: no jump check.
            let t0 = Instant::now();
            let o = pipe.process(None, &g);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            for p in &o.poses {
                found += 1;
                if let Some((_, [x, y, t])) = poses.iter().find(|q| q.0 == p.robot) {
                    worst_p = worst_p.max(((p.x - x).powi(2) + (p.y - y).powi(2)).sqrt());
                    worst_a = worst_a.max(interfaces::angle::wrap(p.theta - t).abs());
                }
            }
        }
        times.sort_by(f64::total_cmp);
        let q =
            |p: f64| times[((p * times.len() as f64).ceil() as usize).clamp(1, times.len()) - 1];
        let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
        node::outln!(
            "| {name} | {mean:.2} | {:.2} | {:.2} | {found} of {} | {:.2} | {:.3} |",
            q(0.5),
            q(0.99),
            4 * frames,
            worst_p * 1e3,
            worst_a.to_degrees()
        );
    }
    Ok(())
}

/// `run`: the localiser over Zenoh.
fn serve(
    config: &Path,
    source: &SourceArgs,
    rate: Option<f64>,
    net: &NetArgs,
) -> anyhow::Result<()> {
    let (loaded, mut pipe) = pipeline(config)?;
    let frames = reader(source)?;
    let live = source.device.is_some();
    let (stop, session) = super::open_session(net)?;
    let keys = net.keys();
    let token = node::token(
        &session,
        &keys.liveliness(0, interfaces::Component::CameraLocalizer),
    )?;
    let publish = &loaded.config.publish;
    let mut out = Served {
        session: &session,
        keys: &keys,
        image_key: keys.camera_image(publish.camera),
        images: ImageClock::new(publish.image_period),
        seqs: BTreeMap::new(),
        tel: Telemetry::new(camera_localizer::pipeline::SENDER, 0.0),
        up: Instant::now(),
        c: BTreeMap::new(),
    };
    let mut last_ms = 0.0;
    tracing::info!(
        "{} robots from {}",
        loaded.config.robots.len(),
        config.display()
    );
    let mut next_due = Instant::now();
    let mut reason = "publishing poses".to_owned();
    while !stop.load(Ordering::Relaxed) {
        out.beat(ComponentState::Active, &reason, Some(last_ms));
        if let Some(r) = rate.filter(|r| *r > 0.0) {
            let now = Instant::now();
            if next_due > now {
                std::thread::sleep(next_due - now);
            }
            next_due = next_due.max(now) + Duration::from_secs_f64(1.0 / r);
        }
        let next = match frames.recv_timeout(Duration::from_millis(200)) {
            Ok(f) => f,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                reason = "waiting for frames".into();
                continue;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => None,
        };
        reason = "publishing poses".into();
        let f = match next {
            None => {
                reason = "end of the frames".into();
                break;
            }
            Some(Ok(f)) => f,
            Some(Err(e)) => {
                tracing::info!("{e}");
                out.count("frame_errors", 1.0);
                if matches!(e, FrameError::Truncated { .. } | FrameError::Read { .. }) {
                    reason = e.to_string();
                    break;
                }
                continue;
            }
        };
        if let Some(why) = wrong_size(&f, &loaded.intrinsics) {
            tracing::info!("{why}");
            out.count("frame_errors", 1.0);
            continue;
        }
        let t0 = Instant::now();
        let o = pipe.process(frame_time(&f, rate, live), &f.image);
        last_ms = t0.elapsed().as_secs_f64() * 1e3;
        out.frame(&f, &o, &pipe, publish);
    }
    out.beat(ComponentState::Poweroff, &reason, None);
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    tracing::info!(
        "stopped after {} frames ({reason})",
        out.c.get("frames").copied().unwrap_or(0.0)
    );
    Ok(())
}

/// The frames of `source`, read on a thread of their own so that a stalled source does not
/// stop the heartbeat or the reaction to SIGINT / SIGTERM (None: the end of the frames).
fn reader(
    source: &SourceArgs,
) -> anyhow::Result<std::sync::mpsc::Receiver<Option<Result<Frame, FrameError>>>> {
    let (frames_tx, frames_rx) =
        std::sync::mpsc::sync_channel::<Option<Result<Frame, FrameError>>>(2);
    let (opened_tx, opened_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let src_args = source.clone();
    std::thread::spawn(move || {
        let mut src = match src_args.open() {
            Ok(s) => {
                let _ = opened_tx.send(Ok(()));
                s
            }
            Err(e) => {
                let _ = opened_tx.send(Err(format!("{e:#}")));
                return;
            }
        };
        loop {
            let f = src.next_frame();
            let end = f.is_none();
            if frames_tx.send(f).is_err() || end {
                return;
            }
        }
    });
    opened_rx
        .recv()
        .map_err(|_| anyhow::anyhow!("the frame reader stopped"))?
        .map_err(anyhow::Error::msg)?;
    Ok(frames_rx)
}

/// What `run` publishes, and its counters.
struct Served<'a> {
    session: &'a zenoh::Session,
    keys: &'a interfaces::keys::Keys,
    image_key: String,
    images: ImageClock,
    seqs: BTreeMap<RobotId, Sequences>,
    tel: Telemetry,
    up: Instant,
    c: BTreeMap<&'static str, f64>,
}

impl Served<'_> {
    fn send(&self, key: String, b: Vec<u8>) {
        let _ = node::put_json(self.session, key, b);
    }

    fn count(&mut self, what: &'static str, n: f64) {
        *self.c.entry(what).or_default() += n;
    }

    /// Heartbeat and status when due (with the last frame's time, `ms`, while running).
    fn beat(&mut self, state: ComponentState, reason: &str, ms: Option<f64>) {
        let c = &self.c;
        let out = self.tel.update(
            self.up.elapsed().as_secs_f64(),
            interfaces::clock::system_stamp(),
            state,
            reason,
            || {
                counters(
                    c.iter()
                        .map(|(k, v)| (*k, *v))
                        .chain(ms.map(|ms| ("ms_per_frame", ms))),
                )
            },
        );
        node::publish_telemetry(self.session, self.keys, &self.tel, out);
    }

    /// One localised frame: its counters, a pose per robot, the frame of every pose (for the
    /// controllers' safety filters), its events, and the image when due.
    fn frame(
        &mut self,
        f: &Frame,
        o: &camera_localizer::pipeline::Output,
        pipe: &camera_localizer::pipeline::Pipeline,
        publish: &camera_localizer::config::Publish,
    ) {
        self.count("frames", 1.0);
        self.count("detections", o.poses.len() as f64);
        for finding in &o.findings {
            let name = match finding {
                camera_localizer::locate::Finding::NotSeen { .. } => "not_seen",
                camera_localizer::locate::Finding::Duplicate { .. } => "duplicates",
                camera_localizer::locate::Finding::NotSquare { .. } => "not_square",
                camera_localizer::locate::Finding::Jump { .. } => "jumps",
            };
            self.count(name, 1.0);
        }
        let poses = o.pose_messages(f.number, f.stamp);
        for p in &poses {
            let mut p = p.clone();
            p.header.seq = self.seqs.entry(p.robot).or_default().next(Stream::Pose);
            if let Ok(b) = codec::encode(&p) {
                self.send(self.keys.robot(p.robot, Stream::Pose), b);
            }
        }
        if let Some(first) = poses.first() {
            let header = interfaces::Header {
                seq: f.number,
                ..first.header
            };
            let frame = interfaces::msg::PoseFrame::of(header, f.number, &poses);
            if let Ok(b) = codec::encode(&frame) {
                self.send(self.keys.robot(interfaces::RobotId(0), Stream::Poses), b);
            }
        }
        for ev in o.event_messages(f.number, f.stamp) {
            tracing::info!("{}: {}", frame_name(f), ev.detail);
            if let Ok(b) = codec::encode(&ev) {
                self.send(self.keys.robot(ev.robot, Stream::CameraEvent), b);
            }
        }
        if self.images.due(f.stamp.as_secs()) {
            match pipe.image_message(
                &f.image,
                o,
                f.number,
                f.stamp,
                publish.camera,
                publish.image_downscale,
            ) {
                Ok(img) => {
                    if let Ok(b) = codec::encode(&img) {
                        self.send(self.image_key.clone(), b);
                    }
                }
                Err(e) => tracing::info!("image of {}: {e}", frame_name(f)),
            }
        }
    }
}
