//! The scenario file: fleet, topology, formation, reference path, initial conditions,
//! disturbances, limits and every parameter of Algorithm 1 (offline and online).

pub use super::faults::*;
use crate::expr::Num;
use crate::ids::RobotId;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One experiment, as read from a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in reports and file names.
    pub name: String,
    /// Free text describing where the numbers come from.
    #[serde(default)]
    pub description: String,
    /// Sampling period T_s in seconds (Section IV: 0.05 s).
    pub sampling_period: Num,
    /// Number of control steps of an experiment run.
    pub steps: u32,
    /// Seed for every random generator of a run.
    #[serde(default)]
    pub seed: u64,
    /// Communication topology and formation.
    pub fleet: Fleet,
    /// The reference path the virtual robots (VMRs) follow, eq. (1).
    pub reference: Reference,
    /// Robot actuator limits and the input box U of (19c).
    pub limits: Limits,
    /// One entry per robot, in any order; ids must be unique.
    pub robots: Vec<RobotSpec>,
    /// Parameters of the offline section of Algorithm 1.
    pub design: DesignParams,
    /// Parameters of the online section of Algorithm 1 and of the comparison methods.
    #[serde(default)]
    pub online: OnlineParams,
    /// What the experiment runner runs and how it scores it.
    #[serde(default)]
    pub experiment: ExperimentParams,
    /// The simulated camera of the live stack (`camera-localizer sim`).
    #[serde(default)]
    pub camera: CameraParams,
    /// Faults injected on purpose (none by default).
    #[serde(default, skip_serializing_if = "is_default")]
    pub faults: Faults,
    /// The robots' footprint (a TurtleBot 2 by default).
    #[serde(default, skip_serializing_if = "is_default")]
    pub robot_body: RobotBody,
    /// The barrier-certificate safety filter (a named addition to the paper; on by default).
    #[serde(default, skip_serializing_if = "is_default")]
    pub safety: SafetyParams,
    /// The stack's ROS 2 face (docs/src/guide/ros2.md): off unless this table is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<Ros2Params>,
}

/// `[ros2]`: the ROS 2 face publishes the fleet's streams as a ROS 2 node would through
/// rmw_zenoh, on this domain.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Ros2Params {
    /// ROS_DOMAIN_ID of the ROS 2 tools that look (0 to 232).
    pub domain_id: u32,
    /// Robot i's topics are under `/<prefix><i>` (`/robot1/pose`).
    #[serde(default = "default_ros2_prefix")]
    pub prefix: String,
}

/// The largest ROS_DOMAIN_ID ROS 2 accepts.
pub const MAX_ROS2_DOMAIN: u32 = 232;

/// The robots' namespaces, `/robot<i>`.
pub const DEFAULT_ROS2_PREFIX: &str = "robot";

fn default_ros2_prefix() -> String {
    DEFAULT_ROS2_PREFIX.into()
}

impl Ros2Params {
    /// Why the stack's key namespace `ns` cannot share the network with this face, if it
    /// cannot: the domain's keys (`<domain>/**`) or rmw_zenoh's tokens (`@ros2_lv/**`) would
    /// hold the stack's own keys, and the recorder's grant to put on them would cover orders
    /// and commands.
    pub fn clash_with(&self, ns: &str) -> Option<String> {
        let first = ns.split('/').next().unwrap_or(ns);
        (first == self.domain_id.to_string() || first == "@ros2_lv").then(|| {
            format!(
                "the namespace `{ns}` lies under the ROS 2 face's keys (`{}/**`, `@ros2_lv/**`): \
                 choose another namespace or another ROS 2 domain",
                self.domain_id
            )
        })
    }

    /// Why these settings cannot name ROS 2 topics, if they cannot: (field, message).
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        if self.domain_id > MAX_ROS2_DOMAIN {
            out.push((
                "domain_id",
                format!(
                    "{} is out of range: ROS_DOMAIN_ID is 0 to {MAX_ROS2_DOMAIN}",
                    self.domain_id
                ),
            ));
        }
        // A ROS name token: a letter, then letters, digits and underscores.
        let mut chars = self.prefix.chars();
        let ok = chars.next().is_some_and(|c| c.is_ascii_alphabetic())
            && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !ok {
            out.push((
                "prefix",
                format!(
                    "`{}` is not a ROS name token (a letter, then letters, digits or `_`)",
                    self.prefix
                ),
            ));
        }
        out
    }
}

/// Every robot is a disc of this radius around its pose; two bodies are in contact when their
/// centres are closer than two radii. The formation must keep `margin` between bodies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotBody {
    /// Radius of the footprint (m; TurtleBot 2: 0.177).
    #[serde(default = "default_body_radius")]
    pub radius: Num,
    /// Clearance the formation keeps between two bodies, and the safety filter with them (m).
    #[serde(default = "default_body_margin")]
    pub margin: Num,
}

/// The TurtleBot 2's (Kobuki) footprint radius.
pub const TURTLEBOT2_RADIUS: f64 = 0.177;

fn default_body_radius() -> Num {
    Num(TURTLEBOT2_RADIUS)
}
fn default_body_margin() -> Num {
    Num(0.05)
}

impl Default for RobotBody {
    fn default() -> Self {
        RobotBody {
            radius: default_body_radius(),
            margin: default_body_margin(),
        }
    }
}

/// The safety filter of each controller (docs/src/guide/bodies.md, "Robots have bodies"): after the MPC's
/// command, the smallest change to it that keeps a barrier condition for every robot within
/// the sensing radius, with a point `projection` ahead of the axle standing for the unicycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SafetyParams {
    /// false: the paper's pure method (the command goes out as the MPC made it).
    #[serde(default = "yes")]
    pub filter: bool,
    /// The discrete-time barrier rate alpha in (0, 1]: h_ij(k+1) >= (1 - alpha) h_ij(k).
    #[serde(default = "default_alpha")]
    pub alpha: Num,
    /// Distance l of the filtered point ahead of the axle (m).
    #[serde(default = "default_projection")]
    pub projection: Num,
    /// Robots whose centres are farther than this are not considered (m); the validator
    /// refuses a radius inside which a constraint could still bind.
    #[serde(default = "default_sensing_radius")]
    pub sensing_radius: Num,
    /// How each pair's barrier budget is split between its two robots.
    #[serde(default)]
    pub budget: Budget,
}

/// The split of a pair's barrier budget (docs/src/guide/bodies.md, "Robots have bodies").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    /// Half each (Wang, Ames and Egerstedt's decentralised form).
    #[default]
    Even,
    /// Shifted by the motion both robots' points had over the last sample (from the camera's
    /// frames): the shares still add up to the pair's budget.
    Motion,
}

/// CHOICE: alpha = 1, h_ij(k+1) >= 0: the least conservative discrete-time condition. With
/// 0.5 the decentralised filter (which does not know the other robot moves away) held robots
/// of dense formations in the MPC's fallback for the whole run (docs/src/guide/bodies.md, "Robots have bodies");
/// the margin in D_s is the room for what the points' model leaves out.
fn default_alpha() -> Num {
    Num(1.0)
}
fn default_projection() -> Num {
    Num(0.05)
}
fn default_sensing_radius() -> Num {
    Num(1.0)
}

impl Default for SafetyParams {
    fn default() -> Self {
        SafetyParams {
            filter: true,
            alpha: default_alpha(),
            projection: default_projection(),
            sensing_radius: default_sensing_radius(),
            budget: Budget::Even,
        }
    }
}

impl Scenario {
    /// Robot `id`'s neighbours in the communication graph (`fleet.edges`), in edge order.
    pub fn neighbours(&self, id: u16) -> Vec<u16> {
        self.fleet
            .edges
            .iter()
            .filter_map(|e| {
                if e.i.0 == id {
                    Some(e.j.0)
                } else if e.j.0 == id {
                    Some(e.i.0)
                } else {
                    None
                }
            })
            .collect()
    }
}

fn is_default<T: Default + PartialEq>(x: &T) -> bool {
    *x == T::default()
}

/// The simulated camera: what it adds to the true poses. Defaults: exact, no latency, no
/// dropout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Standard deviation of the Gaussian noise on x and y (m).
    #[serde(default)]
    pub noise_xy: Num,
    /// Standard deviation of the Gaussian noise on theta (rad).
    #[serde(default)]
    pub noise_theta: Num,
    /// Positions are rounded to multiples of this (m); 0: not rounded.
    #[serde(default)]
    pub quantum_xy: Num,
    /// Headings are rounded to multiples of this (rad); 0: not rounded.
    #[serde(default)]
    pub quantum_theta: Num,
    /// Real time: a pose is published this long after its frame's capture (s).
    #[serde(default)]
    pub latency: Num,
    /// Probability that a robot's pose of a frame is lost.
    #[serde(default)]
    pub dropout: Num,
}

impl Default for CameraParams {
    fn default() -> Self {
        CameraParams {
            noise_xy: Num(0.0),
            noise_theta: Num(0.0),
            quantum_xy: Num(0.0),
            quantum_theta: Num(0.0),
            latency: Num(0.0),
            dropout: Num(0.0),
        }
    }
}

/// The methods of Table I.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    JsonSchema,
    clap::ValueEnum,
)]
pub enum Method {
    /// DIE + IDMPC, integrated compensation, terminal set and penalty from (16) and (18).
    #[serde(rename = "ADRFC")]
    #[value(name = "ADRFC")]
    Adrfc,
    /// As ADRFC with CM1's plain Lyapunov terminal penalty and level-set terminal set.
    #[serde(rename = "CM1")]
    #[value(name = "CM1")]
    Cm1,
    /// DIE + state feedback (15), independent compensation.
    #[serde(rename = "CM2")]
    #[value(name = "CM2")]
    Cm2,
    /// ESO + state feedback (15), independent compensation.
    #[serde(rename = "CM3")]
    #[value(name = "CM3")]
    Cm3,
    /// DIE + IDMPC on the nominal model, compensation added independently.
    #[serde(rename = "CM4")]
    #[value(name = "CM4")]
    Cm4,
    /// ESO + IDMPC on the nominal model, compensation added independently.
    #[serde(rename = "CM5")]
    #[value(name = "CM5")]
    Cm5,
    /// DIE + IDMPC without any disturbance rejection.
    #[serde(rename = "CM6")]
    #[value(name = "CM6")]
    Cm6,
}

impl Method {
    pub const ALL: [Method; 7] = [
        Method::Adrfc,
        Method::Cm1,
        Method::Cm2,
        Method::Cm3,
        Method::Cm4,
        Method::Cm5,
        Method::Cm6,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Adrfc => "ADRFC",
            Method::Cm1 => "CM1",
            Method::Cm2 => "CM2",
            Method::Cm3 => "CM3",
            Method::Cm4 => "CM4",
            Method::Cm5 => "CM5",
            Method::Cm6 => "CM6",
        }
    }
}

/// Which of the two equivalent conic forms of the IDMPC problem is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MpcForm {
    /// (24) exactly: min gamma under the epigraph cone of (23).
    Socp,
    /// The same minimiser with the cost as a quadratic objective.
    Quadratic,
}

/// Online parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OnlineParams {
    /// Bandwidth omega_o (rad/s) of the linear ESO of CM3 and CM5: both observer poles at
    /// 1 - omega_o T_s.
    #[serde(default = "default_eso_bandwidth")]
    pub eso_bandwidth: Num,
    /// Conic form of the IDMPC problem.
    #[serde(default = "default_mpc_form")]
    pub mpc_form: MpcForm,
    /// Stopping rule of the Nash iteration (Algorithm 1 step 6).
    #[serde(default)]
    pub nash_stop: NashStop,
    /// Answer an IDMPC problem exactly without the conic solver where its minimiser is known in
    /// closed form (the unconstrained, box or ellipsoid minimiser); false: Clarabel on every
    /// solve.
    #[serde(default = "yes")]
    pub fast_path: bool,
    /// Real time only (a named departure from the paper): each step starts from the pose the
    /// robot is predicted to have when its command takes effect (the unicycle (2) from the
    /// frame's capture, under the command in flight), against the virtual robot at that time.
    #[serde(default = "yes")]
    pub delay_compensation: bool,
    /// What the delay compensation adds to the measured pose-to-command latency for the
    /// command to reach the wheels (s): the bridge's loop picks a command up within one tick.
    #[serde(default = "default_actuation_delay")]
    pub actuation_delay: Num,
    /// Real time only: a robot stops waiting for another Nash round once the round trip it
    /// measured no longer fits before the step's deadline.
    #[serde(default = "yes")]
    pub adaptive_deadline: bool,
}

fn default_actuation_delay() -> Num {
    Num(0.01)
}

/// When a robot stops the Nash iteration of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum NashStop {
    /// After round q, robot i stops when its own change and every neighbour's change of round q
    /// are at most kappa (a neighbour that has stopped counts as settled), or at q_max. Each
    /// robot decides from what it receives: the rule of the live stack.
    #[default]
    Neighbourhood,
    /// Every robot stops when every robot's change is at most kappa, or at q_max: needs a
    /// global view, so lockstep only.
    Fleet,
}

fn default_eso_bandwidth() -> Num {
    Num(5.0)
}
fn default_mpc_form() -> MpcForm {
    MpcForm::Quadratic
}

impl Default for OnlineParams {
    fn default() -> Self {
        OnlineParams {
            eso_bandwidth: default_eso_bandwidth(),
            mpc_form: default_mpc_form(),
            nash_stop: NashStop::default(),
            fast_path: true,
            delay_compensation: true,
            actuation_delay: default_actuation_delay(),
            adaptive_deadline: true,
        }
    }
}

/// Experiment runner parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExperimentParams {
    /// Methods to run, in order.
    #[serde(default = "all_methods")]
    pub methods: Vec<Method>,
    /// E_f threshold of the convergence step.
    #[serde(default = "default_threshold")]
    pub convergence_threshold: Num,
    /// Steps that must remain after the convergence step, all with E_f below the threshold,
    /// for a run to count as converged (at least the slowest disturbance's period; the
    /// docs/src/paper/experiment.md, "convergence rule").
    #[serde(default = "default_hold")]
    pub convergence_hold: u32,
}

fn default_hold() -> u32 {
    DEFAULT_CONVERGENCE_HOLD
}

/// The default hold: the joint period of the paper's two sinusoids (150 and 200 steps).
pub const DEFAULT_CONVERGENCE_HOLD: u32 = 600;

fn all_methods() -> Vec<Method> {
    Method::ALL.to_vec()
}
fn default_threshold() -> Num {
    Num(0.05)
}

impl Default for ExperimentParams {
    fn default() -> Self {
        ExperimentParams {
            methods: all_methods(),
            convergence_threshold: default_threshold(),
            convergence_hold: default_hold(),
        }
    }
}

/// The undirected communication graph and the desired formation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Fleet {
    /// Undirected edges (a_ij = a_ji = 1), each with the desired angle difference theta^r_ij.
    pub edges: Vec<Edge>,
}

/// One undirected edge i - j of the topology, with theta^r_ij = theta_i - theta_j desired.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Edge {
    pub i: RobotId,
    pub j: RobotId,
    /// Desired difference theta_i - theta_j in radians (theta^r_ji = -theta^r_ij).
    pub theta_r: Num,
}

/// The reference path of the VMRs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Reference {
    /// Counter-clockwise circle travelled with constant v_v and w_v (v_v = w_v * radius).
    Circle {
        centre: [Num; 2],
        radius: Num,
        /// Reference linear velocity v_v (m/s).
        v: Num,
        /// Reference angular velocity w_v (rad/s).
        w: Num,
    },
}

impl Reference {
    /// (v_v, w_v), the linearisation point of the error model (5).
    pub fn velocities(&self) -> (f64, f64) {
        match self {
            Reference::Circle { v, w, .. } => (v.get(), w.get()),
        }
    }
}

/// Actuator limits of the robot and the input box U on u_e.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Maximum |v_a| in m/s (TurtleBot 2: 0.7).
    pub v_max: Num,
    /// Maximum |w_a| in rad/s (TurtleBot 2: 3.14).
    pub w_max: Num,
    /// Lower corner of U, the box on u_e = [v_v cos(theta_e) - v_a, w_v - w_a].
    pub u_e_min: [Num; 2],
    /// Upper corner of U.
    pub u_e_max: [Num; 2],
}

/// One robot: its VMR, its start pose, its disturbance and its estimator's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    pub id: RobotId,
    /// Pinning gain g_i (the diagonal of G).
    pub pinning: Num,
    /// VMR start state (x, y, theta) in the world frame.
    pub vmr_start: [Num; 3],
    /// Robot start pose as an offset (dx, dy, dtheta) from its VMR start state, world frame.
    pub start_offset: [Num; 3],
    /// Angular-velocity disturbance f_di of (2).
    #[serde(default)]
    pub disturbance: Disturbance,
    /// Initial estimates of the observers.
    #[serde(default)]
    pub estimator_start: EstimatorStart,
}

/// Initial estimates of the DIE (10): phi_hat(0) and f_hat(0).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EstimatorStart {
    #[serde(default)]
    pub phi_hat: [Num; 3],
    #[serde(default)]
    pub f_hat: Num,
}

/// A disturbance profile f_d(k), evaluated at the step index k. Each profile is zero for
/// k <= `after_step` (the paper writes "f_d1 = 0.2, k > 50"); `after_step = -1` makes it act
/// from step 0.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Disturbance {
    #[default]
    None,
    /// f_d(k) = amplitude for k > after_step.
    Step { amplitude: Num, after_step: i64 },
    /// f_d(k) = amplitude sin(rad_per_step k + phase) for k > after_step.
    Sine {
        amplitude: Num,
        rad_per_step: Num,
        #[serde(default)]
        phase: Num,
        after_step: i64,
    },
    /// f_d(k) = amplitude cos(rad_per_step k + phase) for k > after_step.
    Cosine {
        amplitude: Num,
        rad_per_step: Num,
        #[serde(default)]
        phase: Num,
        after_step: i64,
    },
}

impl Disturbance {
    /// f_d(k).
    pub fn at(&self, k: u64) -> f64 {
        match *self {
            Disturbance::None => 0.0,
            Disturbance::Step {
                amplitude,
                after_step,
            } => {
                if (k as i64) > after_step {
                    amplitude.get()
                } else {
                    0.0
                }
            }
            Disturbance::Sine {
                amplitude,
                rad_per_step,
                phase,
                after_step,
            } => {
                if (k as i64) > after_step {
                    amplitude.get() * (rad_per_step.get() * k as f64 + phase.get()).sin()
                } else {
                    0.0
                }
            }
            Disturbance::Cosine {
                amplitude,
                rad_per_step,
                phase,
                after_step,
            } => {
                if (k as i64) > after_step {
                    amplitude.get() * (rad_per_step.get() * k as f64 + phase.get()).cos()
                } else {
                    0.0
                }
            }
        }
    }

    /// The period in steps of a sine or cosine profile (None for the others).
    pub fn period_steps(&self) -> Option<f64> {
        match *self {
            Disturbance::Sine { rad_per_step, .. } | Disturbance::Cosine { rad_per_step, .. }
                if rad_per_step.get() != 0.0 =>
            {
                Some(2.0 * std::f64::consts::PI / rad_per_step.get().abs())
            }
            _ => None,
        }
    }

    /// The largest |f_d(k)| the profile can take.
    pub fn bound(&self) -> f64 {
        match *self {
            Disturbance::None => 0.0,
            Disturbance::Step { amplitude, .. }
            | Disturbance::Sine { amplitude, .. }
            | Disturbance::Cosine { amplitude, .. } => amplitude.get().abs(),
        }
    }
}

/// Parameters of the offline section of Algorithm 1 and of the cost (14).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DesignParams {
    /// DIE tuning parameter varpi of (9)-(10).
    pub varpi: Num,
    /// Prediction horizon P of (14).
    pub horizon: u32,
    /// Diagonal of the state weight Q.
    pub q: [Num; 3],
    /// Diagonal of the input weight R.
    pub r: [Num; 2],
    /// Contraction rate h in (0, 1) of (16) and (18).
    pub h: Num,
    /// Nash stopping tolerance kappa of Algorithm 1 step 6.
    pub kappa: Num,
    /// Assumed bound eta on the estimation error ||e_phi|| in Theorems 2-3.
    pub eta: Num,
    /// Assumed bound mu on ||f_hat|| in Theorem 3.
    pub mu: Num,
    /// Maximum number of Nash iterations q_max.
    pub q_max: u32,
    /// Young's-inequality weight epsilon of (13).
    pub epsilon: Num,
    /// Margin tau that makes the strict LMI (13) solvable: the LMI is imposed as Theta <= -tau I.
    #[serde(default = "default_lmi_margin")]
    pub lmi_margin: Num,
    /// Named corrections of the printed formulation (see docs/src/paper/design.md, "Offline design").
    #[serde(default)]
    pub corrections: Corrections,
}

fn default_lmi_margin() -> Num {
    Num(1e-6)
}

/// Corrections of the printed problems (13), (16) and (18). The design tool always solves each
/// problem as printed first and reports what it finds; these select what it solves afterwards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Corrections {
    /// (13): an optional normalisation of max log det P1 (the printed problem is bounded).
    #[serde(default)]
    pub die_normalisation: DieNormalisation,
    /// (16): add the input-admissibility LMIs [u_j^2, K_j W3; *, W3] >= 0, so that the terminal
    /// controller (15) respects U inside E_tcs.
    #[serde(default = "yes")]
    pub terminal_set_input_lmis: bool,
    /// Room on u_e2 that E_tcs leaves for the compensation term -H1 f_hat of (15): the input LMIs
    /// bound |K_2 phi| by the box's half-width minus this value.
    #[serde(default = "default_f_hat_margin")]
    pub terminal_set_f_hat_margin: Num,
    /// (16): keep or drop the estimation-error LMI [(1-sqrt h)^2/(eta lambda^2) I, *; HC, W3] >= 0.
    #[serde(default = "drop_lmi")]
    pub terminal_set_estimation_lmi: EstimationLmi,
    /// (18): keep or drop the estimation-error LMI [(1-sqrt h)^2/(eta lambda^2) I, *; HC, W4] >= 0.
    #[serde(default = "drop_lmi")]
    pub terminal_penalty_estimation_lmi: EstimationLmi,
}

fn yes() -> bool {
    true
}
fn default_f_hat_margin() -> Num {
    Num(0.3)
}
fn drop_lmi() -> EstimationLmi {
    EstimationLmi::Drop
}

impl Default for Corrections {
    fn default() -> Self {
        Corrections {
            die_normalisation: DieNormalisation::default(),
            terminal_set_input_lmis: true,
            terminal_set_f_hat_margin: default_f_hat_margin(),
            terminal_set_estimation_lmi: EstimationLmi::Drop,
            terminal_penalty_estimation_lmi: EstimationLmi::Drop,
        }
    }
}

/// Normalisation of (13).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DieNormalisation {
    /// Solve (13) as printed (the default; bounded when M has two distinct eigenvalues, and
    /// solved in balanced coordinates because its optimum is badly scaled).
    #[default]
    None,
    /// Add P1 <= c I (the optimum then has P1 of order c, and H is a different gain).
    P1UpperBound { c: Num },
}

/// Whether an estimation-error LMI of (16) or (18) is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimationLmi {
    Keep,
    Drop,
}
