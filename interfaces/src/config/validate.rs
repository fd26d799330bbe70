//! Reading and validating scenario files.

use super::scenario::*;
use crate::expr::Num;
use crate::ids::RobotId;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// One field that failed validation.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Dotted path of the field, e.g. `design.h` or `robots[2].pinning`.
    pub field: String,
    /// What the field must satisfy.
    pub message: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "field `{}`: {}", self.field, self.message)
    }
}

/// Why a scenario file could not be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {} invalid field(s):\n{}", .errors.len(), list(.errors))]
    Invalid {
        file: PathBuf,
        errors: Vec<FieldError>,
    },
}

fn list(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| format!("  - {e}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl ConfigError {
    /// The fields that failed validation (empty for I/O and syntax errors).
    pub fn fields(&self) -> Vec<&str> {
        match self {
            ConfigError::Invalid { errors, .. } => {
                errors.iter().map(|e| e.field.as_str()).collect()
            }
            _ => Vec::new(),
        }
    }
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Scenario, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.to_owned(),
            source,
        })?;
        Scenario::from_toml_str(&text, path)
    }

    /// Parses and validates scenario text; `file` is only used in messages.
    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Scenario, ConfigError> {
        let file = file.as_ref().to_owned();
        let scenario: Scenario = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.clone(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let errors = scenario.validate();
        if errors.is_empty() {
            Ok(scenario)
        } else {
            Err(ConfigError::Invalid { file, errors })
        }
    }

    /// The scenario with one field set, as `fleet sweep --set` gives it: `path` is dotted
    /// (`online.eso_bandwidth`, `design.corrections.terminal_set_f_hat_margin`, `robots.2.
    /// pinning`), `value` `true`/`false`, a number or an expression ("pi/4"). The result is validated; `origin`
    /// names where the setting came from in messages.
    pub fn with_setting(
        &self,
        path: &str,
        value: &str,
        origin: &str,
    ) -> Result<Scenario, ConfigError> {
        let bad = |field: &str, message: String| ConfigError::Invalid {
            file: PathBuf::from(origin),
            errors: vec![FieldError {
                field: field.to_owned(),
                message,
            }],
        };
        let mut root = serde_json::to_value(self)
            .map_err(|e| bad(path, format!("the scenario does not serialise: {e}")))?;
        // Tables left out of the serialisation while they hold their defaults can be set too.
        if let serde_json::Value::Object(m) = &mut root {
            for (key, table) in [
                ("robot_body", serde_json::to_value(&self.robot_body)),
                ("safety", serde_json::to_value(&self.safety)),
            ] {
                if let Ok(t) = table {
                    m.entry(key).or_insert(t);
                }
            }
        }
        let mut at = &mut root;
        for (n, key) in path.split('.').enumerate() {
            let so_far = path.split('.').take(n + 1).collect::<Vec<_>>().join(".");
            at = match at {
                serde_json::Value::Object(m) => m
                    .get_mut(key)
                    .ok_or_else(|| bad(&so_far, "no such field in the scenario".into()))?,
                serde_json::Value::Array(a) => {
                    let len = a.len();
                    key.parse::<usize>()
                        .ok()
                        .and_then(|i| a.get_mut(i))
                        .ok_or_else(|| bad(&so_far, format!("not an index below {len}")))?
                }
                _ => return Err(bad(&so_far, "is a value, not a table".into())),
            };
        }
        if at.is_object() || at.is_array() {
            return Err(bad(path, "is a table or a list, not a value".into()));
        }
        let v = value.trim();
        *at = if let Ok(b) = v.parse::<bool>() {
            serde_json::json!(b)
        } else if let Ok(i) = v.parse::<i64>() {
            serde_json::json!(i)
        } else if let Ok(x) = v.parse::<f64>() {
            serde_json::json!(x)
        } else {
            serde_json::Value::String(v.to_owned())
        };
        let scenario: Scenario = serde_json::from_value(root)
            .map_err(|e| bad(path, format!("`{value}` is not valid here: {e}")))?;
        let errors = scenario.validate();
        if errors.is_empty() {
            Ok(scenario)
        } else {
            Err(ConfigError::Invalid {
                file: PathBuf::from(origin),
                errors,
            })
        }
    }

    /// Index of each robot id in `robots` order (the row of M = L + G).
    pub fn robot_index(&self) -> BTreeMap<RobotId, usize> {
        self.robots
            .iter()
            .enumerate()
            .map(|(n, r)| (r.id, n))
            .collect()
    }

    /// A digest of what the scenario says about the method (its canonical JSON, not its TOML
    /// text, so comments and layout do not count; the run's length, seed and description, the
    /// simulated camera and the experiment's methods are left out): FNV-1a, 64 bits, as 16 hex digits. A design records
    /// the digest of the scenario it was made from; controllers refuse a design of another.
    pub fn digest(&self) -> String {
        // What a design and its controllers depend on: not the run's length, seed, text or
        // camera, nor which methods an experiment runs.
        let mut core = self.clone();
        core.description = String::new();
        core.steps = 1;
        core.seed = 0;
        core.camera = Default::default();
        core.experiment = Default::default();
        core.faults = Default::default();
        // The design does not depend on the bodies or the safety filter.
        core.robot_body = Default::default();
        core.safety = Default::default();
        let bytes = serde_json::to_vec(&core).unwrap_or_default();
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        format!("{h:016x}")
    }

    /// The scenario index of a robot id, or None.
    pub fn index_of(&self, id: RobotId) -> Option<usize> {
        self.robots.iter().position(|r| r.id == id)
    }

    /// Number of robots N.
    pub fn n_robots(&self) -> usize {
        self.robots.len()
    }

    /// Every semantic check, as a list of field errors (empty when valid).
    pub fn validate(&self) -> Vec<FieldError> {
        let mut v = Checker::default();
        v.positive("sampling_period", self.sampling_period);
        if self.steps == 0 {
            v.err("steps", "must be at least 1");
        }
        if self.name.trim().is_empty() {
            v.err("name", "must not be empty");
        }

        self.validate_robots(&mut v);
        self.validate_topology(&mut v);
        self.validate_reference(&mut v);
        self.validate_limits(&mut v);
        self.validate_bodies_and_filter(&mut v);
        self.validate_parameters(&mut v);
        self.validate_faults(&mut v);
        if let Some(r) = &self.ros2 {
            for (field, message) in r.problems() {
                v.err(format!("ros2.{field}"), message);
            }
        }
        v.errors
    }

    /// The robots: unique ids, pinning gains, finite starts and disturbances.
    fn validate_robots(&self, v: &mut Checker) {
        if self.robots.is_empty() {
            v.err("robots", "at least one robot is required");
        }
        let mut ids = BTreeSet::new();
        for (n, r) in self.robots.iter().enumerate() {
            let at = format!("robots[{n}]");
            if !ids.insert(r.id) {
                v.err(
                    format!("{at}.id"),
                    format!("robot id {} appears twice", r.id),
                );
            }
            v.range(
                &format!("{at}.pinning"),
                r.pinning,
                0.0,
                f64::INFINITY,
                "[0, inf)",
            );
            for (c, x) in r.vmr_start.iter().chain(&r.start_offset).enumerate() {
                let field = if c < 3 {
                    format!("{at}.vmr_start[{c}]")
                } else {
                    format!("{at}.start_offset[{}]", c - 3)
                };
                v.finite(&field, *x);
            }
            match &r.disturbance {
                Disturbance::None | Disturbance::Step { .. } => {}
                Disturbance::Sine { rad_per_step, .. }
                | Disturbance::Cosine { rad_per_step, .. } => {
                    v.finite(&format!("{at}.disturbance.rad_per_step"), *rad_per_step)
                }
            }
            v.finite(
                &format!("{at}.disturbance.amplitude"),
                Num(r.disturbance.bound()),
            );
        }
    }

    /// The topology: edges between robots of the scenario, and a pinned robot in every
    /// connected component (M = L + G nonsingular).
    fn validate_topology(&self, v: &mut Checker) {
        let ids: BTreeSet<RobotId> = self.robots.iter().map(|r| r.id).collect();
        let mut seen = BTreeSet::new();
        for (n, e) in self.fleet.edges.iter().enumerate() {
            let at = format!("fleet.edges[{n}]");
            for (end, id) in [("i", e.i), ("j", e.j)] {
                if !ids.contains(&id) {
                    v.err(
                        format!("{at}.{end}"),
                        format!("robot {id} is not listed in `robots`"),
                    );
                }
            }
            if e.i == e.j {
                v.err(format!("{at}.j"), "an edge must join two different robots");
            }
            if !seen.insert((e.i.min(e.j), e.i.max(e.j))) {
                v.err(at.clone(), format!("edge {}-{} appears twice", e.i, e.j));
            }
            v.finite(&format!("{at}.theta_r"), e.theta_r);
        }
        // M = L + G is nonsingular iff every connected component has a pinned robot.
        if v.errors.is_empty() {
            for comp in self.components() {
                if comp.iter().all(|id| {
                    self.robots
                        .iter()
                        .find(|r| r.id == *id)
                        .is_some_and(|r| r.pinning.get() == 0.0)
                }) {
                    let names: Vec<String> = comp.iter().map(|id| id.to_string()).collect();
                    v.err(
                        "robots[].pinning",
                        format!(
                            "robots {{{}}} form a component with no pinned robot (g_i > 0): \
                             M = L + G would be singular",
                            names.join(", ")
                        ),
                    );
                }
            }
        }
    }

    /// The reference and its consistency with the VMR starts and the formation.
    fn validate_reference(&self, v: &mut Checker) {
        let (vv, wv) = self.reference.velocities();
        match &self.reference {
            Reference::Circle { centre, radius, .. } => {
                v.positive("reference.radius", *radius);
                v.positive("reference.v", Num(vv));
                v.positive("reference.w", Num(wv));
                v.finite("reference.centre[0]", centre[0]);
                v.finite("reference.centre[1]", centre[1]);
                if v.errors.is_empty() {
                    let r = radius.get();
                    if ((vv / wv) - r).abs() > 1e-6 * r {
                        v.err(
                            "reference.v",
                            format!(
                                "v / w = {:.6} must equal the radius {r} for a circle",
                                vv / wv
                            ),
                        );
                    }
                    for (n, rb) in self.robots.iter().enumerate() {
                        let [x, y, th] = rb.vmr_start.map(Num::get);
                        let (dx, dy) = (x - centre[0].get(), y - centre[1].get());
                        let dist = dx.hypot(dy);
                        if (dist - r).abs() > 1e-6 * r.max(1.0) {
                            v.err(
                                format!("robots[{n}].vmr_start"),
                                format!("is {dist:.6} m from the centre, not on the circle of radius {r}"),
                            );
                        } else {
                            // Counter-clockwise tangent heading.
                            let tangent = dy.atan2(dx) + std::f64::consts::FRAC_PI_2;
                            if crate::angle::wrap(th - tangent).abs() > 1e-6 {
                                v.err(
                                    format!("robots[{n}].vmr_start[2]"),
                                    format!(
                                        "heading {th:.6} is not the counter-clockwise tangent {:.6}",
                                        crate::angle::wrap(tangent)
                                    ),
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// The limits.
    fn validate_limits(&self, v: &mut Checker) {
        v.positive("limits.v_max", self.limits.v_max);
        v.positive("limits.w_max", self.limits.w_max);
        for c in 0..2 {
            let (lo, hi) = (self.limits.u_e_min[c].get(), self.limits.u_e_max[c].get());
            // Zero must be an interior point of U, else u_e = 0 (on the path) is not admissible.
            if !(lo < 0.0 && hi > 0.0 && lo.is_finite() && hi.is_finite()) {
                v.err(
                    format!("limits.u_e_min[{c}]"),
                    format!(
                        "U = [{lo}, {hi}] on u_e{} must contain 0 in its interior",
                        c + 1
                    ),
                );
            }
        }
    }

    /// Bodies and the safety filter.
    fn validate_bodies_and_filter(&self, v: &mut Checker) {
        v.positive("robot_body.radius", self.robot_body.radius);
        v.range(
            "robot_body.margin",
            self.robot_body.margin,
            0.0,
            f64::INFINITY,
            "[0, inf)",
        );
        v.range(
            "safety.alpha",
            self.safety.alpha,
            f64::MIN_POSITIVE,
            1.0,
            "(0, 1]",
        );
        v.positive("safety.projection", self.safety.projection);
        v.positive("safety.sensing_radius", self.safety.sensing_radius);
        if v.errors.is_empty() {
            self.validate_bodies(v);
        }
    }

    /// The algorithm parameters.
    fn validate_parameters(&self, v: &mut Checker) {
        let d = &self.design;
        v.positive("design.varpi", d.varpi);
        if d.horizon == 0 || d.horizon > 100 {
            v.err(
                "design.horizon",
                format!("{} is out of range [1, 100]", d.horizon),
            );
        }
        for c in 0..3 {
            v.positive(&format!("design.q[{c}]"), d.q[c]);
        }
        for c in 0..2 {
            v.positive(&format!("design.r[{c}]"), d.r[c]);
        }
        v.open_range("design.h", d.h, 0.0, 1.0);
        v.positive("design.kappa", d.kappa);
        v.positive("design.eta", d.eta);
        v.range("design.mu", d.mu, 0.0, f64::INFINITY, "[0, inf)");
        if d.q_max == 0 {
            v.err("design.q_max", "must be at least 1");
        }
        v.positive("design.epsilon", d.epsilon);
        let c = &self.camera;
        for (f, x) in [
            ("camera.noise_xy", c.noise_xy),
            ("camera.noise_theta", c.noise_theta),
            ("camera.quantum_xy", c.quantum_xy),
            ("camera.quantum_theta", c.quantum_theta),
            ("camera.latency", c.latency),
        ] {
            v.range(f, x, 0.0, f64::INFINITY, "[0, inf)");
        }
        v.range("camera.dropout", c.dropout, 0.0, 1.0, "[0, 1]");
        v.open_range(
            "design.lmi_margin",
            d.lmi_margin,
            0.0,
            d.epsilon.get().min(1.0),
        );
        if let DieNormalisation::P1UpperBound { c } = d.corrections.die_normalisation {
            v.positive("design.corrections.die_normalisation.c", c);
        }
        let half_width = (-self.limits.u_e_min[1].get()).min(self.limits.u_e_max[1].get());
        let m = d.corrections.terminal_set_f_hat_margin.get();
        if !(m >= 0.0 && m < half_width) {
            v.err(
                "design.corrections.terminal_set_f_hat_margin",
                format!("{m} is out of range [0, {half_width}) (the half-width of U on u_e2)"),
            );
        }
        let wo = self.online.eso_bandwidth.get() * self.sampling_period.get();
        if !(wo > 0.0 && wo < 1.0) {
            v.err(
                "online.eso_bandwidth",
                format!(
                    "{} is out of range (0, {}) (omega_o T_s must lie in (0, 1))",
                    self.online.eso_bandwidth.get(),
                    1.0 / self.sampling_period.get()
                ),
            );
        }
        let ad = self.online.actuation_delay.get();
        if !(ad.is_finite() && (0.0..1.0).contains(&ad)) {
            v.err(
                "online.actuation_delay",
                format!("{ad} is out of range [0, 1) s"),
            );
        }
        if self.experiment.methods.is_empty() {
            v.err("experiment.methods", "at least one method is required");
        }
        v.positive(
            "experiment.convergence_threshold",
            self.experiment.convergence_threshold,
        );
        // A hold shorter than a disturbance's period could call a lull between its peaks
        // convergence.
        let hold = f64::from(self.experiment.convergence_hold);
        if hold < 1.0 {
            v.err("experiment.convergence_hold", "must be at least 1 step");
        }
        for r in &self.robots {
            if let Some(period) = r.disturbance.period_steps() {
                // (2 pi / (pi / 100) is 199.99999999999997 in floating point: rounded first.)
                let period = (period * 1e9).round() / 1e9;
                if hold < period.ceil() {
                    v.err(
                        "experiment.convergence_hold",
                        format!(
                            "{hold} steps is shorter than the period of robot {}'s disturbance \
                             ({} steps); a run counts as converged only after E_f has stayed \
                             below the threshold for at least the slowest period (the hold \
                             covers each disturbance's period, not the joint period of all; \
                             give their joint period to see every combination of phases)",
                            r.id,
                            period.ceil()
                        ),
                    );
                }
            }
        }
    }

    /// Bodies: the formation's steady state (the VMRs, which turn rigidly about the circle's
    /// centre, so one instant stands for all) keeps every two bodies `margin` apart; no two
    /// robots start overlapping; with the safety filter on, its sensing radius reaches every
    /// robot whose constraint can bind, and the steady state does not make it act (else it would
    /// hold the formation off its own reference).
    fn validate_bodies(&self, v: &mut Checker) {
        const SHOWN: usize = 8;
        let r = self.robot_body.radius.get();
        let margin = self.robot_body.margin.get();
        let vmr: Vec<[f64; 3]> = self
            .robots
            .iter()
            .map(|b| b.vmr_start.map(Num::get))
            .collect();
        let start: Vec<[f64; 3]> = self
            .robots
            .iter()
            .zip(&vmr)
            .map(|(b, p)| {
                let o = b.start_offset.map(Num::get);
                [p[0] + o[0], p[1] + o[1], p[2] + o[2]]
            })
            .collect();
        let id = |n: usize| self.robots[n].id;
        let pairs =
            |v: &mut Checker, field: &str, what: &dyn Fn(usize, usize) -> Option<String>| {
                let mut bad = 0usize;
                for b in 0..self.robots.len() {
                    for a in 0..b {
                        if let Some(m) = what(a, b) {
                            bad += 1;
                            if bad <= SHOWN {
                                v.err(format!("robots[{b}].{field}"), m);
                            }
                        }
                    }
                }
                if bad > SHOWN {
                    v.err(
                        format!("robots[].{field}"),
                        format!("and {} more pairs like these", bad - SHOWN),
                    );
                }
            };
        let xy = |p: &[f64; 3]| [p[0], p[1]];
        pairs(v, "vmr_start", &|a, b| {
            let sep = crate::body::separation(xy(&vmr[a]), xy(&vmr[b]), r);
            (sep < margin).then(|| {
                format!(
                    "robots {} and {} are {:.3} m apart in the formation: their bodies (robot_body.radius = {r}) \
                     would be {sep:.3} m apart, less than robot_body.margin = {margin} \
                     (`fleet scenario circle` makes formations that fit)",
                    id(a),
                    id(b),
                    sep + 2.0 * r
                )
            })
        });
        pairs(v, "start_offset", &|a, b| {
            let sep = crate::body::separation(xy(&start[a]), xy(&start[b]), r);
            (sep < 0.0).then(|| {
                format!(
                    "robots {} and {} start {:.3} m apart: their bodies (robot_body.radius = {r}) overlap by {:.3} m",
                    id(a),
                    id(b),
                    sep + 2.0 * r,
                    -sep
                )
            })
        });
        if !self.safety.filter {
            return;
        }
        let bar = crate::body::Barrier::of(self);
        let needed = bar.sensing_needed();
        let sensing = self.safety.sensing_radius.get();
        if sensing < needed {
            v.err(
                "safety.sensing_radius",
                format!(
                    "{sensing} m is shorter than {needed:.3} m, the centre distance within which a barrier \
                     constraint can still bind at the base's speed limits"
                ),
            );
        }
        let (vv, wv) = self.reference.velocities();
        let point = |p: &[f64; 3]| crate::body::point_ahead(*p, bar.l);
        let speed = |p: &[f64; 3]| crate::body::point_velocity(p[2], vv, wv, bar.l);
        let needs = bar.reach_at(vv.hypot(bar.l * wv));
        pairs(v, "vmr_start", &|a, b| {
            let (pa, pb) = (point(&vmr[a]), point(&vmr[b]));
            let d = [pa[0] - pb[0], pa[1] - pb[1]];
            let ok = bar.holds(d, speed(&vmr[a])) && bar.holds([-d[0], -d[1]], speed(&vmr[b]));
            (!ok).then(|| {
                format!(
                    "robots {} and {}: on the formation's reference the safety filter would act \
                     (their points {:.3} m apart; at the reference speed it stays clear from {needs:.3} m): \
                     space the formation wider (`fleet scenario circle` does) or set safety.filter = false",
                    id(a),
                    id(b),
                    d[0].hypot(d[1])
                )
            })
        });
    }

    /// The `[faults]` table: probabilities in [0, 1], delays finite and at least 0, robots of
    /// the scenario, windows of at least one step.
    fn validate_faults(&self, v: &mut Checker) {
        let f = &self.faults;
        let known = |id: RobotId| self.robots.iter().any(|r| r.id == id);
        let robot = |v: &mut Checker, field: String, id: RobotId| {
            if !known(id) {
                v.err(field, format!("robot {id} is not in the scenario"));
            }
        };
        for (n, l) in f.links.iter().enumerate() {
            let at = format!("faults.links[{n}]");
            for (name, x) in [
                ("loss", l.loss),
                ("duplicate", l.duplicate),
                ("reorder", l.reorder),
            ] {
                v.range(&format!("{at}.{name}"), x, 0.0, 1.0, "[0, 1]");
            }
            for (name, x) in [("delay", l.delay), ("jitter", l.jitter)] {
                v.range(&format!("{at}.{name}"), x, 0.0, 3600.0, "[0, 3600] s");
            }
            if let Some(id) = l.from {
                if l.stream != FaultStream::Plan {
                    v.err(
                        format!("{at}.from"),
                        format!(
                            "only plan links have a sending robot (a {} comes from the {})",
                            l.stream.as_str(),
                            if l.stream == FaultStream::Pose {
                                "camera"
                            } else {
                                "robot's own controller"
                            }
                        ),
                    );
                } else {
                    robot(v, format!("{at}.from"), id);
                }
            }
            if let Some(id) = l.to {
                robot(v, format!("{at}.to"), id);
            }
            if l.steps == Some(0) {
                v.err(
                    format!("{at}.steps"),
                    "must be at least 1 (absent: to the end)",
                );
            }
        }
        for (n, p) in f.partitions.iter().enumerate() {
            let at = format!("faults.partitions[{n}]");
            if p.robots.is_empty() || p.robots.len() >= self.robots.len() {
                v.err(
                    format!("{at}.robots"),
                    format!(
                        "must name between 1 and {} robots (the others form the other side)",
                        self.robots.len().saturating_sub(1)
                    ),
                );
            }
            for (m, &id) in p.robots.iter().enumerate() {
                robot(v, format!("{at}.robots[{m}]"), id);
            }
            if p.steps == 0 {
                v.err(format!("{at}.steps"), "must be at least 1");
            }
        }
        for (table, list) in [
            ("camera_dropouts", &f.camera_dropouts),
            ("base_links", &f.base_links),
        ] {
            for (n, w) in list.iter().enumerate() {
                let at = format!("faults.{table}[{n}]");
                robot(v, format!("{at}.robot"), w.robot);
                if w.steps == 0 {
                    v.err(format!("{at}.steps"), "must be at least 1");
                }
            }
        }
        for (n, c) in f.crashes.iter().enumerate() {
            let at = format!("faults.crashes[{n}]");
            robot(v, format!("{at}.robot"), c.robot);
            if c.restart_after == Some(0) {
                v.err(
                    format!("{at}.restart_after"),
                    "must be at least 1 step (absent: the controller stays down)",
                );
            }
            // Two crashes of one robot must not overlap: a restart would be ambiguous.
            for (m, d) in f.crashes.iter().enumerate().take(n) {
                if d.robot == c.robot && (d.down_at(c.at_step) || c.down_at(d.at_step)) {
                    v.err(
                        format!("{at}.at_step"),
                        format!("overlaps faults.crashes[{m}] of the same robot"),
                    );
                }
            }
        }
    }

    /// Connected components of the topology, as sets of robot ids.
    pub fn components(&self) -> Vec<BTreeSet<RobotId>> {
        let mut comps: Vec<BTreeSet<RobotId>> = Vec::new();
        let mut unvisited: BTreeSet<RobotId> = self.robots.iter().map(|r| r.id).collect();
        while let Some(&start) = unvisited.iter().next() {
            let mut comp = BTreeSet::new();
            let mut stack = vec![start];
            while let Some(id) = stack.pop() {
                if !unvisited.remove(&id) {
                    continue;
                }
                comp.insert(id);
                for e in &self.fleet.edges {
                    if e.i == id {
                        stack.push(e.j);
                    } else if e.j == id {
                        stack.push(e.i);
                    }
                }
            }
            comps.push(comp);
        }
        comps
    }
}

#[derive(Default)]
struct Checker {
    errors: Vec<FieldError>,
}

impl Checker {
    fn err(&mut self, field: impl Into<String>, message: impl Into<String>) {
        self.errors.push(FieldError {
            field: field.into(),
            message: message.into(),
        });
    }
    fn finite(&mut self, field: &str, x: Num) {
        if !x.get().is_finite() {
            self.err(field, format!("{} is not a finite number", x.get()));
        }
    }
    fn positive(&mut self, field: &str, x: Num) {
        let x = x.get();
        if !(x.is_finite() && x > 0.0) {
            self.err(field, format!("{x} is out of range (0, inf)"));
        }
    }
    fn open_range(&mut self, field: &str, x: Num, lo: f64, hi: f64) {
        let x = x.get();
        if !(x > lo && x < hi) {
            self.err(field, format!("{x} is out of range ({lo}, {hi})"));
        }
    }
    fn range(&mut self, field: &str, x: Num, lo: f64, hi: f64, shown: &str) {
        let x = x.get();
        if x.is_nan() || x < lo || x > hi {
            self.err(field, format!("{x} is out of range {shown}"));
        }
    }
}
