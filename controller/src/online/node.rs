//! One robot's controller as a sans-IO state machine for Algorithm 1's online section:
//! `begin_step` (step 3: the pose of camera frame k arrives; the virtual robot (1) and the
//! tracking error (3) give y_e, then the warm-start plan), `nash_round` (steps 4-6, called once
//! per round with the neighbours' latest plans, whether they come from memory or a network),
//! `stops_after` (step 6's stopping rule, decided from what the robot received), `final_plan`
//! and `finish_step` (step 7: inverse map, actuator limits, observer update). The lockstep world
//! and the live service drive the same machine.

use super::die::{Die, NeighbourOutput};
use super::eso::Eso;
use super::methods::{
    Compensation, ControllerKind, MethodConfig, ObserverKind, TerminalIngredients,
};
use super::mpc::{Mpc, MpcData, MpcError, MpcSetup, Variant};
use super::safety::{Filtered, Previous, SafetyFilter};
use super::transform::{inverse_map, realised_u_e, tracking_error, ActuatorLimits};
use super::{fixed23, fixed3, Model5, V2, V3};
use crate::certified::Certified;
use crate::model::ErrorModel;
use interfaces::angle::wrap;
use interfaces::config::{Method, Scenario};
use interfaces::msg::{ControlMode, ControllerState, FramePose, Plan, SafetyAction, SolveStatus};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use nalgebra::{Matrix2x3, Matrix3, Vector3};
use plant::VirtualRobot;

/// What step 7's safety filter sees.
enum Around<'a> {
    /// No filtering (no filter, or a driver without frames: lockstep without the filter).
    Unfiltered,
    /// The robot's own pose and the camera's frame.
    Frame([f64; 3], &'a [FramePose]),
    /// A filter without a frame: fail safe.
    Blind,
}

/// A neighbour j of robot i with its weight a_ij.
#[derive(Debug, Clone, Copy)]
pub struct Neighbour {
    pub id: RobotId,
    pub a_ij: f64,
}

#[derive(Debug, Clone)]
enum Observer {
    Die(Die),
    Eso(Eso),
}

/// What a Nash round produced.
#[derive(Debug, Clone)]
pub struct RoundResult {
    pub plan: Plan,
    /// ||u^{q+1}(k) - u^q(k)|| of Algorithm 1 step 6.
    pub change: f64,
}

/// What a step produced: the command and the state to report.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Applied u_e (after compensation and U) and its realisation after the actuator limits.
    pub u_e: V2,
    pub v: f64,
    pub w: f64,
    pub state: ControllerState,
    /// What the safety filter did (None without it or without a frame of poses).
    pub safety: Option<Filtered>,
}

/// One robot's controller.
#[derive(Debug)]
pub struct RobotController {
    pub id: RobotId,
    pub method: Method,
    cfg: MethodConfig,
    model: ErrorModel,
    /// (5) and the gains K, H and P3 of E_tcs on fixed-size types.
    m5: Model5,
    k_gain: Matrix2x3<f64>,
    h_gain: Matrix3<f64>,
    p3: Matrix3<f64>,
    neighbours: Vec<Neighbour>,
    g_i: f64,
    horizon: usize,
    u_min: V2,
    u_max: V2,
    limits: ActuatorLimits,
    /// The barrier-certificate safety filter (None with `[safety] filter = false`).
    safety: Option<SafetyFilter>,
    /// The filter's last step: (step, own pose, the robots around), for its budget split.
    safety_before: Option<(u64, [f64; 3], Vec<FramePose>)>,
    observer: Observer,
    mpc: Option<Mpc>,
    kappa: f64,
    q_max: u32,
    /// The virtual robot (1) and the step its pose is for.
    vmr_start: VirtualRobot,
    vmr: VirtualRobot,
    vmr_step: u64,
    ts: f64,
    late_plans: u64,
    // Per-step state.
    step: u64,
    stamp: Stamp,
    seq: u64,
    y: V3,
    y_corr: V3,
    u_plan: Vec<V2>,
    phi_plan: Vec<V3>,
    mode: ControlMode,
    status: SolveStatus,
    rounds: u32,
    solver_iterations: u32,
    fallbacks: u64,
    /// Solves of the step and of the run that took the exact fast path, and all solves.
    fast_solves: u64,
    solves: u64,
    /// The neighbours' DIE residuals (y_j, y_hat_j) of the last round run, for the round-0
    /// correction of the next step.
    neighbour_outputs: Vec<NeighbourOutput>,
    /// The data of the last IDMPC solve (for recording and re-solving).
    last_mpc: Option<MpcData>,
    /// The (v_a, w_a) of the last command (the one in flight when the next frame is taken).
    last_command: (f64, f64),
    /// Delay compensation: how far the error moves between the frame and the moment this
    /// step's command acts (zero without it); plans start from phi_hat + lead.
    lead: V3,
    /// Delay compensation: the latency (s) the lead was predicted over (the last command
    /// drives the error for that long into the sample).
    latency: f64,
}

impl RobotController {
    /// Builds robot `index` (in scenario order) for a method, from the scenario and its design.
    pub fn new(
        s: &Scenario,
        d: &Certified,
        method: Method,
        index: usize,
    ) -> Result<RobotController, MpcError> {
        let cfg = MethodConfig::of(method);
        let spec = &s.robots[index];
        let neighbours: Vec<Neighbour> = s
            .robots
            .iter()
            .enumerate()
            .filter(|(j, _)| d.topology.adjacency[(index, *j)] != 0.0)
            .map(|(j, r)| Neighbour {
                id: r.id,
                a_ij: d.topology.adjacency[(index, j)],
            })
            .collect();
        let g_i = spec.pinning.get();
        let m_ii = neighbours.iter().map(|n| n.a_ij).sum::<f64>() + g_i;
        let (p3, p4) = match cfg.terminal {
            TerminalIngredients::Designed => (d.p3.clone(), d.p4.clone()),
            TerminalIngredients::Cm1 => (d.cm1_p3.clone(), d.cm1_p4.clone()),
        };
        let u_min = s.limits.u_e_min.map(|x| x.get());
        let u_max = s.limits.u_e_max.map(|x| x.get());
        let horizon = s.design.horizon as usize;
        let phi0 = spec.estimator_start.phi_hat.map(|x| x.get());
        let f0 = spec.estimator_start.f_hat.get();
        let m5 = Model5::of(&d.model);
        let observer = match cfg.observer {
            ObserverKind::Die => Observer::Die(Die::new(&m5, s.design.varpi.get(), phi0, f0)),
            ObserverKind::Eso => {
                Observer::Eso(Eso::new(d.model.ts, s.online.eso_bandwidth.get(), phi0, f0))
            }
        };
        let mpc = match cfg.controller {
            ControllerKind::Mpc => Some(Mpc::new(
                &d.model,
                MpcSetup {
                    horizon,
                    q: d.q.clone(),
                    r: d.r.clone(),
                    p4,
                    p3: p3.clone(),
                    u_min,
                    u_max,
                    m_ii,
                    form: s.online.mpc_form,
                    fast_path: s.online.fast_path,
                    max_iter: super::mpc::MAX_ITER,
                },
            )?),
            ControllerKind::Feedback => None,
        };
        Ok(RobotController {
            id: spec.id,
            method,
            cfg,
            model: d.model.clone(),
            m5,
            k_gain: fixed23(d.k()),
            h_gain: fixed3(&d.h),
            p3: fixed3(&p3),
            neighbours,
            g_i,
            horizon,
            u_min,
            u_max,
            limits: ActuatorLimits {
                v_max: s.limits.v_max.get(),
                w_max: s.limits.w_max.get(),
            },
            safety: SafetyFilter::of(s),
            safety_before: None,
            observer,
            mpc,
            kappa: s.design.kappa.get(),
            q_max: s.design.q_max,
            vmr_start: VirtualRobot::of_scenario(s, index),
            vmr: VirtualRobot::of_scenario(s, index),
            vmr_step: 0,
            ts: s.sampling_period.get(),
            late_plans: 0,
            step: 0,
            stamp: Stamp(0),
            seq: 0,
            y: [0.0; 3],
            y_corr: [0.0; 3],
            u_plan: vec![[0.0; 2]; horizon],
            phi_plan: Vec::new(),
            mode: ControlMode::Terminal,
            status: SolveStatus::NotRun,
            rounds: 0,
            solver_iterations: 0,
            fallbacks: 0,
            fast_solves: 0,
            solves: 0,
            neighbour_outputs: Vec::new(),
            last_mpc: None,
            last_command: (0.0, 0.0),
            lead: [0.0; 3],
            latency: 0.0,
        })
    }

    pub fn neighbours(&self) -> &[Neighbour] {
        &self.neighbours
    }

    pub fn phi_hat(&self) -> V3 {
        match &self.observer {
            Observer::Die(d) => d.phi_hat.into(),
            Observer::Eso(e) => e.phi_hat.into(),
        }
    }

    pub fn f_hat(&self) -> f64 {
        match &self.observer {
            Observer::Die(d) => d.f_hat(),
            Observer::Eso(e) => e.f_hat,
        }
    }

    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// IDMPC solves since start, and how many of them the exact fast path answered.
    pub fn solve_counts(&self) -> (u64, u64) {
        (self.solves, self.fast_solves)
    }

    /// The IDMPC problem's fixed data (None for the feedback methods).
    pub fn mpc_setup(&self) -> Option<&MpcSetup> {
        self.mpc.as_ref().map(|m| &m.setup)
    }

    /// The data of the last IDMPC solve of the current step, if one ran.
    pub fn last_mpc_data(&self) -> Option<&MpcData> {
        self.last_mpc.as_ref()
    }

    /// How the current step's input was chosen.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    fn header(&mut self) -> Header {
        self.seq += 1;
        Header {
            stamp: self.stamp,
            seq: self.seq,
            sender: Sender {
                system: self.id.0,
                component: Component::Controller,
            },
        }
    }

    fn plan(&mut self, round: u32, change: f64, done: bool) -> Plan {
        Plan {
            header: self.header(),
            robot: self.id,
            step: self.step,
            round,
            y_e: self.y,
            y_hat: self.phi_hat(),
            phi_hat: self.phi_plan.clone(),
            u_e: self.u_plan.clone(),
            change,
            done,
        }
    }

    /// The virtual robot's pose (1) at step k (stepped forward from its start, one sample at a
    /// time, so that every driver gets the same bits).
    pub fn reference_at(&mut self, k: u64) -> [f64; 3] {
        if k < self.vmr_step {
            self.vmr = self.vmr_start.clone();
            self.vmr_step = 0;
        }
        while self.vmr_step < k {
            self.vmr.step(self.ts);
            self.vmr_step += 1;
        }
        let p = self.vmr.pose;
        [p.x, p.y, p.theta]
    }

    /// The most Nash rounds of a step (q_max).
    pub fn q_max(&self) -> u32 {
        self.q_max
    }

    /// Counts neighbour plans a driver replaced because they missed a deadline (reported in the
    /// controller state).
    pub fn count_late_plans(&mut self, n: u64) {
        self.late_plans += n;
    }

    /// The constant term of the prediction (19a) for this method: B_f f_hat + H Y (INT),
    /// H Y (DIE without integrated compensation), the ESO's correction beta1 (y - phi_hat)
    /// (ESO, which compensates independently).
    ///
    /// Named choice (ESO plans): the roll-out holds the ESO's output injection of step k over
    /// the horizon, as the DIE methods hold H Y(k), so that the plan's first step is the
    /// ESO's own prediction of phi_hat(k+1); without it the plan contradicts the observer
    /// from its first step, and the Nash rounds chase the difference.
    fn drift(&self) -> V3 {
        let hy = self.h_gain * Vector3::from(self.y_corr);
        match (self.cfg.observer, self.cfg.compensation) {
            (ObserverKind::Eso, _) => match &self.observer {
                Observer::Eso(e) => e.correction(self.y).into(),
                Observer::Die(_) => [0.0; 3],
            },
            (ObserverKind::Die, Compensation::Integrated) => {
                (self.f_hat() * self.m5.b_f + hy).into()
            }
            (ObserverKind::Die, _) => hy.into(),
        }
    }

    /// The compensation -H1 f_hat = [0, f_hat] of (15) (zero for CM6, which does not use
    /// f_hat).
    fn compensation(&self) -> V2 {
        match self.cfg.compensation {
            Compensation::None => [0.0, 0.0],
            _ => [0.0, self.f_hat()],
        }
    }

    /// The part of the compensation that plans leave out and step 7 adds: all of it for
    /// independent compensation (IND plans are nominal: the MPC plans on the model without
    /// the disturbance, and its terminal-controller and fallback plans do too), none otherwise.
    fn applied_offset(&self) -> V2 {
        match self.cfg.compensation {
            Compensation::Independent => self.compensation(),
            _ => [0.0, 0.0],
        }
    }

    fn clip(&self, u: V2) -> V2 {
        [
            u[0].clamp(self.u_min[0], self.u_max[0]),
            u[1].clamp(self.u_min[1], self.u_max[1]),
        ]
    }

    /// Eq. (19a) with the method's constant term, one step: A_e phi + B_e u + drift.
    fn predict(&self, phi: V3, u: V2, drift: V3) -> V3 {
        self.m5
            .step(&Vector3::from(phi), u, &Vector3::from(drift))
            .into()
    }

    /// Where this step's plans start: phi_hat(k), plus the delay compensation's lead.
    fn plan_start(&self) -> V3 {
        let p = self.phi_hat();
        [
            p[0] + self.lead[0],
            p[1] + self.lead[1],
            p[2] + self.lead[2],
        ]
    }

    /// The delay compensation's lead of the current step and the latency (s) it was predicted
    /// over (zero without it).
    pub fn lead(&self) -> (V3, f64) {
        (self.lead, self.latency)
    }

    /// The plan of the inputs `u` from phi_hat(k) on this method's prediction model.
    fn roll_out(&self, u: &[V2]) -> Vec<V3> {
        let drift = self.drift();
        let mut phi = Vec::with_capacity(u.len() + 1);
        phi.push(self.plan_start());
        for ul in u {
            let last = phi[phi.len() - 1];
            phi.push(self.predict(last, *ul, drift));
        }
        phi
    }

    /// Eq. (15): the applied input sat_U(-K phi - H1 f_hat) along the plan. The plan holds it
    /// less the part step 7 adds ([`Self::applied_offset`]), so that for IND methods it is the
    /// nominal input whose roll-out on the nominal model (no B_f f_hat) is what the observer
    /// predicts once the compensation cancels B_f f_hat (B_e (-H1 f_hat) = -B_f f_hat); for
    /// INT methods the compensation stays in the plan and the roll-out carries B_f f_hat.
    fn terminal_plan(&self) -> (Vec<V2>, Vec<V3>) {
        let drift = self.drift();
        let comp = self.compensation();
        let off = self.applied_offset();
        let mut phi = vec![self.plan_start()];
        let mut u = Vec::with_capacity(self.horizon);
        for l in 0..self.horizon {
            let kx = self.k_gain * Vector3::from(phi[l]);
            let applied = self.clip([-kx[0] + comp[0], -kx[1] + comp[1]]);
            let ul = [applied[0] - off[0], applied[1] - off[1]];
            u.push(ul);
            phi.push(self.predict(phi[l], ul, drift));
        }
        (u, phi)
    }

    fn in_terminal_set(&self) -> bool {
        let x = self.plan_start();
        let v: f64 = (0..3)
            .map(|i| (0..3).map(|j| x[i] * self.p3[(i, j)] * x[j]).sum::<f64>())
            .sum();
        v <= 1.0
    }

    /// Step 3: the robot's measured pose (x, y, theta) for camera frame k arrives. The tracking
    /// error (3) is taken against the virtual robot (1) at step k. Returns the tracking error
    /// and the round-0 plan (see [`Self::begin_step_with_error`]).
    pub fn begin_step(&mut self, k: u64, stamp: Stamp, pose: [f64; 3]) -> (V3, Plan) {
        self.begin_step_ahead(k, stamp, pose, 0.0)
    }

    /// Step 3 with delay compensation (a named departure from the paper, real time only): the
    /// command of this step takes effect `latency` seconds after the frame was captured, so the
    /// plan starts from the error the robot will have then. The pose is predicted with the
    /// unicycle (2) under the command in flight (the last one, its turn rate with f_hat where
    /// the method compensates) and the virtual robot (1) is advanced by the same time; the
    /// difference of the two tracking errors (3) is the lead. The observer keeps the measured
    /// y_e (its model (5) is of the sampled error, and an innovation taken against a predicted
    /// pose would feed the prediction's own error back into f_hat); only the plans and step 7
    /// start from phi_hat + lead. With `latency` 0 (the stepped clock, lockstep) the lead is
    /// zero and this is [`Self::begin_step`] exactly. Returns the measured y_e.
    pub fn begin_step_ahead(
        &mut self,
        k: u64,
        stamp: Stamp,
        pose: [f64; 3],
        latency: f64,
    ) -> (V3, Plan) {
        let reference = self.reference_at(k);
        let y_e = tracking_error(reference, pose);
        let latency = if latency > 0.0 && latency.is_finite() {
            latency
        } else {
            0.0
        };
        let lead = if latency > 0.0 {
            let f = match self.cfg.compensation {
                Compensation::None => 0.0,
                _ => self.f_hat(),
            };
            let (v, w) = self.last_command;
            let at = |p: [f64; 3]| plant::Pose2 {
                x: p[0],
                y: p[1],
                theta: p[2],
            };
            let robot = plant::unicycle_step(at(pose), v, w + f, latency);
            let vmr = plant::unicycle_step(at(reference), self.model.v_v, self.model.w_v, latency);
            let ahead = tracking_error([vmr.x, vmr.y, vmr.theta], [robot.x, robot.y, robot.theta]);
            // The heading error is an angle: the lead is the short way round.
            [
                ahead[0] - y_e[0],
                ahead[1] - y_e[1],
                wrap(ahead[2] - y_e[2]),
            ]
        } else {
            [0.0; 3]
        };
        (y_e, self.begin_step_led(k, stamp, y_e, lead, latency))
    }

    /// Step 3 from the tracking error y_e(k) = phi_e(k) itself (re-simulation feeds recorded
    /// errors). Returns the round-0 plan (the previous plan shifted one step, re-rolled from
    /// phi_hat(k)), which carries y_e and y_hat for the neighbours' DIE corrections.
    pub fn begin_step_with_error(&mut self, k: u64, stamp: Stamp, y_e: V3) -> Plan {
        self.begin_step_led(k, stamp, y_e, [0.0; 3], 0.0)
    }

    /// [`Self::begin_step_with_error`] with the delay compensation's lead and the latency it
    /// was predicted over (see [`Self::begin_step_ahead`]); re-simulation feeds the recorded
    /// ones.
    pub fn begin_step_led(
        &mut self,
        k: u64,
        stamp: Stamp,
        y_e: V3,
        lead: V3,
        latency: f64,
    ) -> Plan {
        self.lead = lead;
        self.latency = latency;
        self.step = k;
        self.stamp = stamp;
        self.y = y_e;
        self.y_corr = [0.0; 3];
        self.rounds = 0;
        self.solver_iterations = 0;
        self.status = SolveStatus::NotRun;
        self.last_mpc = None;
        // CHOICE (round 0 and HY(k)): the prediction (19a) carries H Y(k), whose neighbour
        // terms need y_j(k) - y_hat_j(k), known only once the round-0 plans arrive. The
        // warm-start roll-out takes the own term from y(k) and the neighbours' terms from their
        // residuals of the last round run (the previous step); a neighbour not heard from then
        // is left out, as in a round with its plan missing.
        if let Observer::Die(_) = self.observer {
            self.y_corr = Die::correction(y_e, self.phi_hat(), self.g_i, &self.neighbour_outputs);
        }
        let mut u: Vec<V2> = self.u_plan.iter().skip(1).copied().collect();
        let last = u.last().copied().unwrap_or([0.0; 2]);
        u.resize(self.horizon, last);
        let phi = self.roll_out(&u);
        self.u_plan = u;
        self.phi_plan = phi;
        self.plan(0, 0.0, false)
    }

    /// Steps 4-6, one Nash round q >= 1 with the neighbours' latest plans for this step.
    /// Plans from other robots or other steps are ignored; a missing neighbour keeps its heading
    /// prediction at zero error.
    pub fn nash_round(&mut self, q: u32, plans: &[Plan]) -> RoundResult {
        self.rounds = q;
        let mine: Vec<&Plan> = self
            .neighbours
            .iter()
            .filter_map(|n| {
                plans
                    .iter()
                    .find(|p| p.robot == n.id && p.step == self.step)
            })
            .collect();
        if let Observer::Die(_) = self.observer {
            let outs: Vec<NeighbourOutput> = self
                .neighbours
                .iter()
                .filter_map(|n| {
                    mine.iter()
                        .find(|p| p.robot == n.id)
                        .map(|p| NeighbourOutput {
                            a_ij: n.a_ij,
                            y: p.y_e,
                            y_hat: p.y_hat,
                        })
                })
                .collect();
            self.y_corr = Die::correction(self.y, self.phi_hat(), self.g_i, &outs);
            self.neighbour_outputs = outs;
        }
        let previous = self.u_plan.first().copied().unwrap_or([0.0; 2]);
        let use_terminal =
            self.cfg.controller == ControllerKind::Feedback || self.in_terminal_set();
        if use_terminal || self.mpc.is_none() {
            let (u, phi) = self.terminal_plan();
            self.u_plan = u;
            self.phi_plan = phi;
            self.mode = if self.cfg.controller == ControllerKind::Feedback {
                ControlMode::Feedback
            } else {
                ControlMode::Terminal
            };
        } else {
            let neighbour_heading: Vec<f64> = (1..self.horizon)
                .map(|l| {
                    self.neighbours
                        .iter()
                        .map(|n| {
                            mine.iter()
                                .find(|p| p.robot == n.id)
                                .and_then(|p| p.phi_hat.get(l))
                                .map_or(0.0, |x| n.a_ij * x[2])
                        })
                        .sum()
                })
                .collect();
            let data = MpcData {
                phi_hat: self.plan_start(),
                drift: self.drift(),
                neighbour_heading,
            };
            let Some(mpc) = self.mpc.as_mut() else {
                return RoundResult {
                    plan: self.plan(q, 0.0, false),
                    change: 0.0,
                };
            };
            let full = mpc.solve(&data, Variant::Full);
            self.last_mpc = Some(data.clone());
            self.solver_iterations += full.iterations;
            self.solves += 1;
            self.fast_solves += u64::from(full.fast);
            let solved =
                |s: SolveStatus| matches!(s, SolveStatus::Solved | SolveStatus::AlmostSolved);
            if solved(full.status) {
                self.status = full.status;
                self.mode = ControlMode::Mpc;
                self.u_plan = full.u;
                self.phi_plan = full.phi;
            } else {
                // Fallback 1: the same problem without the terminal constraint (19d).
                let relaxed = mpc.solve(&data, Variant::Relaxed);
                self.solver_iterations += relaxed.iterations;
                self.solves += 1;
                self.fast_solves += u64::from(relaxed.fast);
                self.status = full.status;
                self.mode = ControlMode::Fallback;
                if solved(relaxed.status) {
                    self.u_plan = relaxed.u;
                    self.phi_plan = relaxed.phi;
                } else {
                    // Fallback 2: the terminal controller (15), saturated to U.
                    let (u, phi) = self.terminal_plan();
                    self.u_plan = u;
                    self.phi_plan = phi;
                }
            }
        }
        let now = self.u_plan.first().copied().unwrap_or([0.0; 2]);
        let change = (now[0] - previous[0]).hypot(now[1] - previous[1]);
        RoundResult {
            plan: self.plan(q, change, false),
            change,
        }
    }

    /// Step 6, decided from what this robot received: after round q (own change `change`), it
    /// stops when q = q_max, or when its change and every neighbour's are at most kappa.
    /// `latest` holds the neighbours' newest plans of this step: a round-q plan carries its
    /// change, a plan marked `done` is settled, and a neighbour with no plan of this step
    /// (dropped, or replaced after a deadline) counts as settled too.
    pub fn stops_after(&self, q: u32, change: f64, latest: &[Plan]) -> bool {
        if q >= self.q_max {
            return true;
        }
        change <= self.kappa
            && self.neighbours.iter().all(|n| {
                latest
                    .iter()
                    .find(|p| p.robot == n.id && p.step == self.step)
                    .is_none_or(|p| p.done || (p.round == q && p.change <= self.kappa))
            })
    }

    /// The final plan of the step, marked `done`: published once the robot stops iterating, so
    /// that neighbours still iterating use it for their further rounds.
    pub fn final_plan(&mut self) -> Plan {
        let round = self.rounds;
        self.plan(round, 0.0, true)
    }

    /// Step 7: the first input of the final plan (plus the independent compensation, in every
    /// mode, once) clipped to U, through the inverse map and the actuator limits; then the
    /// observer steps with the u_e the limited command realises. `solve_time` is the time the
    /// driver measured in this step's Nash rounds (the core reads no clock); it is reported.
    pub fn finish_step(&mut self, solve_time: f64) -> StepOutput {
        self.finish_step_among(solve_time, None)
    }

    /// Whether this controller filters its commands (`[safety] filter`).
    pub fn has_safety_filter(&self) -> bool {
        self.safety.is_some()
    }

    /// [`Self::finish_step`] with the safety filter (docs/src/guide/bodies.md, "Robots have bodies"): `around`
    /// is the robot's own measured pose of the step and the camera's frame of every robot's
    /// pose. The filter acts on (v_a, w_a) after the inverse map and the actuator limits, and
    /// the observer is told the u_e of the filtered command (the one the base runs). Without
    /// a filter or a frame the command is the MPC's.
    pub fn finish_step_among(
        &mut self,
        solve_time: f64,
        around: Option<([f64; 3], &[FramePose])>,
    ) -> StepOutput {
        let around = match around {
            Some((pose, frame)) => Around::Frame(pose, frame),
            None => Around::Unfiltered,
        };
        self.finish(solve_time, around)
    }

    /// Step 7 for a robot whose safety filter has no frame of the robots around it (real
    /// time, the camera's frames lost): it fails safe, the command is zero (`Stopped`), and
    /// the observer is told so. Without a filter this is [`Self::finish_step`].
    pub fn finish_step_blind(&mut self, solve_time: f64) -> StepOutput {
        self.finish(solve_time, Around::Blind)
    }

    fn finish(&mut self, solve_time: f64, around: Around) -> StepOutput {
        if self.mode == ControlMode::Fallback {
            self.fallbacks += 1;
        }
        let first = self.u_plan.first().copied().unwrap_or([0.0; 2]);
        let off = self.applied_offset();
        let u_e = self.clip([first[0] + off[0], first[1] + off[1]]);
        let (v_v, w_v) = (self.model.v_v, self.model.w_v);
        let phi_hat = self.phi_hat();
        let f_hat = self.f_hat();
        // The inverse map at the heading error the command acts at (with delay compensation,
        // the predicted one), and the observer told the u_e that command realises there.
        let theta_e = self.plan_start()[2];
        let mut act = inverse_map(u_e, v_v, w_v, theta_e, self.limits);
        let safety = match (&self.safety, around) {
            (Some(_), Around::Blind) => {
                (act.v, act.w) = (0.0, 0.0);
                Some(Filtered {
                    v: 0.0,
                    w: 0.0,
                    action: SafetyAction::Stopped,
                    around: Vec::new(),
                    nearest: None,
                })
            }
            (Some(f), Around::Frame(pose, frame)) => {
                let previous = self
                    .safety_before
                    .as_ref()
                    .filter(|(k, _, _)| {
                        f.budget == interfaces::config::Budget::Motion && k + 1 == self.step
                    })
                    .map(|(_, p, around)| Previous {
                        pose: *p,
                        around,
                        ts: self.ts,
                    });
                let out = f.filter_after(self.id, pose, act.v, act.w, frame, previous.as_ref());
                (act.v, act.w) = (out.v, out.w);
                self.safety_before = Some((self.step, pose, out.around.clone()));
                Some(out)
            }
            _ => None,
        };
        let (v0, w0) = std::mem::replace(&mut self.last_command, (act.v, act.w));
        let realised = realised_u_e(act.v, act.w, v_v, w_v, theta_e);
        // Delay compensation, the observer's side: between this frame and the next the error
        // is driven by the last command for the first `latency` seconds and by this one for
        // the rest of the period, so the observer steps with that mix (Ts-weighted) instead of
        // this command alone. A latency of a period or more is taken as one period.
        let observed = if self.latency > 0.0 {
            let a = (self.latency / self.ts).min(1.0);
            // The last command's u_e at this step's heading error, as this one's.
            let before = realised_u_e(v0, w0, v_v, w_v, theta_e);
            [
                a * before[0] + (1.0 - a) * realised[0],
                a * before[1] + (1.0 - a) * realised[1],
            ]
        } else {
            realised
        };
        let realised = observed;
        match &mut self.observer {
            Observer::Die(d) => d.update(&self.m5, &self.h_gain, realised, self.y_corr),
            Observer::Eso(e) => e.update(&self.m5, self.y, realised),
        }
        let state = ControllerState {
            header: self.header(),
            robot: self.id,
            step: self.step,
            phi_e: self.y,
            phi_hat,
            f_hat,
            u_e,
            v: act.v,
            w: act.w,
            mode: self.mode,
            solver_status: self.status,
            solve_time,
            saturated: act.saturated,
            nash_rounds: self.rounds,
            safety: safety.as_ref().map_or(SafetyAction::Off, |f| f.action),
            fallbacks: self.fallbacks,
            late_plans: self.late_plans,
        };
        StepOutput {
            u_e,
            v: act.v,
            w: act.w,
            state,
            safety,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::online::oracle;

    fn sub3(a: V3, b: V3) -> V3 {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    use interfaces::expr::Num;

    /// Robot 1 of the paper scenario (neighbour robot 2, g = 1) on a hand-made design whose
    /// terminal set is {x'x <= 1/p3}.
    fn robot(method: Method, p3: f64, phi0: V3, f0: f64) -> (RobotController, [[f64; 3]; 2]) {
        let mut s = oracle::paper();
        s.robots[0].estimator_start.phi_hat = phi0.map(Num);
        s.robots[0].estimator_start.f_hat = Num(f0);
        let (d, k, _) = oracle::certified(&s, p3);
        (RobotController::new(&s, &d, method, 0).unwrap(), k)
    }

    /// One robot alone (its neighbour's plans never arrive) on the linear model (5) with a
    /// constant f_d: the largest first-round change over the last 100 of 400 steps.
    fn settled_change(method: Method, p3: f64) -> f64 {
        let (mut c, _) = robot(method, p3, [0.0; 3], 0.0);
        let (a, b) = oracle::model(c.ts, c.model.v_v, c.model.w_v);
        let f_d = 0.2;
        let mut phi = [0.05, -0.03, 0.1];
        let mut worst = 0.0f64;
        for k in 0..400u64 {
            c.begin_step_with_error(k, Stamp(0), phi);
            let r = c.nash_round(1, &[]);
            if k >= 300 {
                worst = worst.max(r.change);
            }
            let out = c.finish_step(0.0);
            assert!(
                k < 100 || !out.state.saturated,
                "{method:?} p3 {p3} step {k}"
            );
            // What the limited command realises; B_f f_d = [0, 0, -Ts f_d].
            let (v_v, w_v) = (c.model.v_v, c.model.w_v);
            let u = realised_u_e(out.v, out.w, v_v, w_v, out.state.phi_hat[2]);
            phi = oracle::step(&a, &b, phi, u, [0.0, 0.0, -c.ts * f_d]);
        }
        assert!(
            (c.f_hat() - f_d).abs() < 1e-6,
            "{method:?}: f_hat {}",
            c.f_hat()
        );
        worst
    }

    /// Delay compensation: the step starts from the error between the virtual robot and the
    /// robot `latency` ahead, under the command in flight with f_hat on its turn rate; checked
    /// against a fine Euler integration of (2) and (1), not the exact arcs the code uses.
    #[test]
    fn delay_compensation_starts_from_the_pose_when_the_command_acts() {
        let stepped = || {
            let (mut c, _) = robot(Method::Adrfc, 1e6, [0.0; 3], 0.2);
            c.begin_step(0, Stamp(0), [0.2, 2.3, 0.6]);
            c.nash_round(1, &[]);
            let out = c.finish_step(0.0);
            (c, out.v, out.w)
        };
        let pose = [0.25, 2.32, 0.62];
        // Latency 0 is the step without compensation: with a command in flight, the lead is
        // exactly zero (the prediction over no time moves nothing), so the plan starts from
        // phi_hat itself.
        let (mut a, _, _) = stepped();
        let (_, plan0) = a.begin_step_ahead(1, Stamp(0), pose, 0.0);
        let (lead0, latency0) = a.lead();
        assert_eq!(
            (lead0[0], lead0[1], lead0[2], latency0),
            (0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(plan0.phi_hat[0], a.phi_hat());
        let (mut c, v, w) = stepped();
        assert!(v.abs() > 0.1, "a command in flight: v = {v}");
        let f = c.f_hat();
        let tau = 0.03;
        let reference = c.reference_at(1);
        let (y, plan) = c.begin_step_ahead(1, Stamp(0), pose, tau);
        let euler = |mut p: [f64; 3], v: f64, w: f64| {
            let n = 100_000;
            let dt = tau / n as f64;
            for _ in 0..n {
                p = [
                    p[0] + v * p[2].cos() * dt,
                    p[1] + v * p[2].sin() * dt,
                    p[2] + w * dt,
                ];
            }
            p
        };
        let robot = euler(pose, v, w + f);
        let vmr = euler(reference, c.model.v_v, c.model.w_v);
        let want = tracking_error(vmr, robot);
        // The observer keeps the measured error; the plan starts from phi_hat + lead, where
        // the lead is how far the error moves until the command acts.
        let plain = tracking_error(reference, pose);
        assert_eq!(y, plain);
        let (lead, _) = c.lead();
        for i in 0..3 {
            let moved = want[i] - plain[i];
            assert!((lead[i] - moved).abs() < 1e-6, "{lead:?} against {moved}");
        }
        assert!(lead[0].abs() > 1e-3, "the error moves: {lead:?}");
        let start = plan.phi_hat[0];
        let phi_hat = c.phi_hat();
        for i in 0..3 {
            assert!((start[i] - phi_hat[i] - lead[i]).abs() < 1e-12);
        }
    }

    /// IND methods plan on the nominal model: once the estimate has settled, the plan's second
    /// input is what the next step computes, so the first round changes nothing (it was about
    /// 0.22 f_hat, above kappa, while the terminal plan rolled B_e f_hat without B_f f_hat).
    #[test]
    fn with_a_settled_estimate_the_first_round_changes_below_kappa() {
        let kappa = oracle::paper().design.kappa.get();
        for method in [Method::Cm4, Method::Cm2, Method::Adrfc, Method::Cm5] {
            // Inside a large terminal set (the terminal controller (15)) and outside a small one
            // (the IDMPC).
            for p3 in [1e-3, 1e6] {
                let ch = settled_change(method, p3);
                assert!(ch < 1e-3 * kappa, "{method:?} p3 = {p3}: change {ch}");
            }
        }
    }

    fn clip(u: V2) -> V2 {
        let s = oracle::paper();
        let (lo, hi) = (s.limits.u_e_min, s.limits.u_e_max);
        [
            u[0].clamp(lo[0].get(), hi[0].get()),
            u[1].clamp(lo[1].get(), hi[1].get()),
        ]
    }

    fn minus_k(k: &[[f64; 3]; 2], x: V3) -> V2 {
        [
            -(0..3).map(|j| k[0][j] * x[j]).sum::<f64>(),
            -(0..3).map(|j| k[1][j] * x[j]).sum::<f64>(),
        ]
    }

    /// Both solves fail (Clarabel gets one iteration, no fast path): the terminal controller
    /// (15) is applied, with the compensation -H1 f_hat once (it was added twice for CM4).
    /// Step 7 with the safety filter: a blind step stops the robot and the observer is told
    /// the zero command; a frame with nobody near leaves the MPC's command as it is.
    #[test]
    fn a_filter_without_a_frame_stops_and_one_with_nobody_near_leaves_the_command() {
        let phi0 = [0.3, 0.05, -0.1];
        let run = |blind: bool| {
            let (mut c, _) = robot(Method::Adrfc, 1e6, phi0, 0.0);
            assert!(c.has_safety_filter());
            c.begin_step_with_error(0, Stamp(0), phi0);
            c.nash_round(1, &[]);
            let far = [FramePose {
                robot: RobotId(9),
                x: 50.0,
                y: 50.0,
                theta: 0.0,
            }];
            let out = if blind {
                c.finish_step_blind(0.0)
            } else {
                c.finish_step_among(0.0, Some(([0.0, 0.0, 0.0], &far)))
            };
            (out, c.last_command)
        };
        let (out, last) = run(true);
        assert_eq!((out.v, out.w, last), (0.0, 0.0, (0.0, 0.0)));
        assert_eq!(out.state.safety, SafetyAction::Stopped);
        let (out, last) = run(false);
        assert_eq!(out.state.safety, SafetyAction::Clear);
        assert!(out.v != 0.0 && last == (out.v, out.w));
        // The same command as without any frame, bit for bit.
        let (mut c, _) = robot(Method::Adrfc, 1e6, phi0, 0.0);
        c.begin_step_with_error(0, Stamp(0), phi0);
        c.nash_round(1, &[]);
        let plain = c.finish_step(0.0);
        assert_eq!(
            (plain.v.to_bits(), plain.w.to_bits()),
            (out.v.to_bits(), out.w.to_bits())
        );
        assert_eq!(plain.state.safety, SafetyAction::Off);
    }

    #[test]
    fn the_last_fallback_applies_the_compensation_once() {
        let phi0 = [0.3, 0.05, -0.1];
        for method in [Method::Cm4, Method::Adrfc] {
            let (mut c, k) = robot(method, 1e6, phi0, 0.2);
            let setup = MpcSetup {
                fast_path: false,
                max_iter: 1,
                ..c.mpc_setup().unwrap().clone()
            };
            c.mpc = Some(Mpc::new(&c.model, setup).unwrap());
            c.begin_step_with_error(0, Stamp(0), phi0);
            c.nash_round(1, &[]);
            assert_eq!(c.mode(), ControlMode::Fallback);
            assert_eq!(c.solve_counts(), (2, 0));
            let want = {
                let u = minus_k(&k, phi0);
                clip([u[0], u[1] + 0.2])
            };
            let out = c.finish_step(0.0);
            assert_eq!(out.state.fallbacks, 1);
            assert_eq!(out.state.solver_status, SolveStatus::MaxIterations);
            for i in 0..2 {
                assert!(
                    (out.u_e[i] - want[i]).abs() < 1e-12,
                    "{method:?}: u_e {:?}, (15) {want:?}",
                    out.u_e
                );
            }
        }
    }

    /// (19d) cannot be met from far out with a tiny terminal set: the relaxed problem's answer
    /// is used, marked and counted; the fallback chain stops there.
    #[test]
    fn an_infeasible_terminal_constraint_falls_back_to_the_relaxed_problem() {
        let phi0 = [1.5, -1.0, 1.2];
        let (mut c, _) = robot(Method::Adrfc, 1e8, phi0, 0.0);
        c.begin_step_with_error(0, Stamp(0), phi0);
        c.nash_round(1, &[]);
        assert_eq!(c.mode(), ControlMode::Fallback);
        let data = c.last_mpc_data().unwrap().clone();
        let mut m = Mpc::new(&c.model, c.mpc_setup().unwrap().clone()).unwrap();
        let full = m.solve(&data, Variant::Full);
        assert!(!matches!(
            full.status,
            SolveStatus::Solved | SolveStatus::AlmostSolved
        ));
        let relaxed = m.solve(&data, Variant::Relaxed);
        assert_eq!(c.u_plan, relaxed.u);
        let out = c.finish_step(0.0);
        assert_eq!((out.state.fallbacks, c.fallbacks()), (1, 1));
        assert_eq!(out.state.solver_status, full.status);
    }

    /// Round 0's roll-out carries H Y(k) as the solve's prediction does: alone, Y = g (y -
    /// y_hat), so phi(k+1|k) = A phi_hat + B u + B_f f_hat + H g (y - phi_hat).
    #[test]
    fn the_round_zero_plan_carries_the_output_correction() {
        let (mut c, _) = robot(Method::Adrfc, 1e-3, [0.0; 3], 0.0);
        let y = [0.1, 0.05, 0.2];
        let p = c.begin_step_with_error(0, Stamp(0), y);
        // phi_hat = 0, f_hat = 0, u = 0 (no plan yet), g = 1, H = diag(0.32, 0.32, 0.34).
        let want = [0.32 * y[0], 0.32 * y[1], 0.34 * y[2]];
        for i in 0..3 {
            assert!(
                (p.phi_hat[1][i] - want[i]).abs() < 1e-15,
                "{:?}",
                p.phi_hat[1]
            );
        }
    }

    fn plan_of(robot: u16, step: u64, y_e: V3, y_hat: V3, heading: f64) -> Plan {
        Plan {
            header: Header {
                stamp: Stamp(0),
                seq: 1,
                sender: Sender {
                    system: robot,
                    component: Component::Controller,
                },
            },
            robot: RobotId(robot),
            step,
            round: 0,
            y_e,
            y_hat,
            phi_hat: vec![[0.0, 0.0, heading]; 9],
            u_e: vec![[0.0; 2]; 8],
            change: 0.0,
            done: false,
        }
    }

    /// Robot 2 (neighbours 1 and 3, a = 1, g = 1) hears only from robot 1: robot 3 adds nothing
    /// to the formation term (its heading prediction counts as zero) nor to Y; at the next
    /// step's round 0 the neighbour residuals of this round are used.
    #[test]
    fn a_missing_neighbour_plan_is_left_out() {
        let mut s = oracle::paper();
        s.robots[1].estimator_start.phi_hat = [Num(0.8), Num(-0.5), Num(0.6)];
        let (d, _, _) = oracle::certified(&s, 1e6);
        let mut c = RobotController::new(&s, &d, Method::Adrfc, 1).unwrap();
        let y = [0.9, -0.4, 0.5];
        c.begin_step_with_error(0, Stamp(0), y);
        let r1 = [0.02, -0.01, 0.03];
        c.nash_round(1, &[plan_of(1, 0, r1, [0.0; 3], 0.25)]);
        let data = c.last_mpc_data().unwrap();
        assert_eq!(data.neighbour_heading, vec![0.25; 7]);
        // H Y with Y = g e + a_12 (e - e_1), e = y - phi_hat.
        let e = sub3(y, [0.8, -0.5, 0.6]);
        let yc: V3 = std::array::from_fn(|i| 2.0 * e[i] - r1[i]);
        let h = [0.32, 0.32, 0.34];
        let f = c.f_hat();
        let want: V3 = std::array::from_fn(|i| h[i] * yc[i] + if i == 2 { -c.ts * f } else { 0.0 });
        for i in 0..3 {
            assert!(
                (data.drift[i] - want[i]).abs() < 1e-15,
                "{:?} {want:?}",
                data.drift
            );
        }
        c.final_plan();
        c.finish_step(0.0);
        let y1 = [0.85, -0.35, 0.45];
        c.begin_step_with_error(1, Stamp(0), y1);
        let e = sub3(y1, c.phi_hat());
        let want: V3 = std::array::from_fn(|i| 2.0 * e[i] - r1[i]);
        for i in 0..3 {
            assert!((c.y_corr[i] - want[i]).abs() < 1e-15);
        }
    }
}
