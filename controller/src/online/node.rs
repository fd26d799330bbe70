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
use super::transform::{inverse_map, realised_u_e, tracking_error, ActuatorLimits};
use super::{add3, b_e_u, mat_vec3, scale3, V2, V3};
use crate::certified::Certified;
use crate::model::ErrorModel;
use faer::Mat;
use interfaces::config::{Method, Scenario};
use interfaces::msg::{ControlMode, ControllerState, Plan, SolveStatus};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use plant::VirtualRobot;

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
}

/// One robot's controller.
#[derive(Debug)]
pub struct RobotController {
    pub id: RobotId,
    pub method: Method,
    cfg: MethodConfig,
    model: ErrorModel,
    k_gain: Mat<f64>,
    h_gain: Mat<f64>,
    p3: Mat<f64>,
    neighbours: Vec<Neighbour>,
    g_i: f64,
    horizon: usize,
    u_min: V2,
    u_max: V2,
    limits: ActuatorLimits,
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
    /// The data of the last IDMPC solve (for recording and re-solving).
    last_mpc: Option<MpcData>,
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
        let observer = match cfg.observer {
            ObserverKind::Die => Observer::Die(Die::new(&d.model, s.design.varpi.get(), phi0, f0)),
            ObserverKind::Eso => {
                Observer::Eso(Eso::new(&d.model, s.online.eso_bandwidth.get(), phi0, f0))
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
                },
            )?),
            ControllerKind::Feedback => None,
        };
        Ok(RobotController {
            id: spec.id,
            method,
            cfg,
            model: d.model.clone(),
            k_gain: d.k().clone(),
            h_gain: d.h.clone(),
            p3,
            neighbours,
            g_i,
            horizon,
            u_min,
            u_max,
            limits: ActuatorLimits {
                v_max: s.limits.v_max.get(),
                w_max: s.limits.w_max.get(),
            },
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
            last_mpc: None,
        })
    }

    pub fn neighbours(&self) -> &[Neighbour] {
        &self.neighbours
    }

    pub fn phi_hat(&self) -> V3 {
        match &self.observer {
            Observer::Die(d) => d.phi_hat,
            Observer::Eso(e) => e.phi_hat,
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

    /// Counts neighbour plans a driver replaced because they missed a deadline (reported in the
    /// controller state).
    pub fn count_late_plans(&mut self, n: u64) {
        self.late_plans += n;
    }

    /// The constant term of the prediction (19a) for this method: B_f f_hat + H Y (INT),
    /// H Y (DIE without integrated compensation), nothing (ESO).
    fn drift(&self) -> V3 {
        let hy = mat_vec3(&self.h_gain, &self.y_corr);
        match (self.cfg.observer, self.cfg.compensation) {
            (ObserverKind::Eso, _) => [0.0; 3],
            (ObserverKind::Die, Compensation::Integrated) => {
                let bf = [
                    self.model.b_f[(0, 0)],
                    self.model.b_f[(1, 0)],
                    self.model.b_f[(2, 0)],
                ];
                add3(scale3(self.f_hat(), bf), hy)
            }
            (ObserverKind::Die, _) => hy,
        }
    }

    /// Compensation -H1 f_hat = [0, f_hat] used by the terminal controller (15).
    fn compensation(&self) -> V2 {
        match self.cfg.compensation {
            Compensation::None => [0.0, 0.0],
            _ => [0.0, self.f_hat()],
        }
    }

    fn clip(&self, u: V2) -> V2 {
        [
            u[0].clamp(self.u_min[0], self.u_max[0]),
            u[1].clamp(self.u_min[1], self.u_max[1]),
        ]
    }

    /// Eq. (15): u = -K phi_hat - H1 f_hat (clipped to U), and the plan it implies.
    fn terminal_plan(&self) -> (Vec<V2>, Vec<V3>) {
        let drift = self.drift();
        let comp = self.compensation();
        let mut phi = vec![self.phi_hat()];
        let mut u = Vec::with_capacity(self.horizon);
        for l in 0..self.horizon {
            let kx = mat_vec2(&self.k_gain, &phi[l]);
            let ul = self.clip([-kx[0] + comp[0], -kx[1] + comp[1]]);
            u.push(ul);
            let next = add3(
                add3(mat_vec3(&self.model.a_e, &phi[l]), b_e_u(&self.model, ul)),
                drift,
            );
            phi.push(next);
        }
        (u, phi)
    }

    fn in_terminal_set(&self) -> bool {
        let x = self.phi_hat();
        let v: f64 = (0..3)
            .map(|i| (0..3).map(|j| x[i] * self.p3[(i, j)] * x[j]).sum::<f64>())
            .sum();
        v <= 1.0
    }

    /// Step 3: the robot's measured pose (x, y, theta) for camera frame k arrives. The tracking
    /// error (3) is taken against the virtual robot (1) at step k. Returns the tracking error
    /// and the round-0 plan (see [`Self::begin_step_with_error`]).
    pub fn begin_step(&mut self, k: u64, stamp: Stamp, pose: [f64; 3]) -> (V3, Plan) {
        let reference = self.reference_at(k);
        let y_e = tracking_error(reference, pose);
        (y_e, self.begin_step_with_error(k, stamp, y_e))
    }

    /// Step 3 from the tracking error y_e(k) = phi_e(k) itself (re-simulation feeds recorded
    /// errors). Returns the round-0 plan (the previous plan shifted one step, re-rolled from
    /// phi_hat(k)), which carries y_e and y_hat for the neighbours' DIE corrections.
    pub fn begin_step_with_error(&mut self, k: u64, stamp: Stamp, y_e: V3) -> Plan {
        self.step = k;
        self.stamp = stamp;
        self.y = y_e;
        self.y_corr = [0.0; 3];
        self.rounds = 0;
        self.solver_iterations = 0;
        self.status = SolveStatus::NotRun;
        self.last_mpc = None;
        let mut u: Vec<V2> = self.u_plan.iter().skip(1).copied().collect();
        let last = u.last().copied().unwrap_or([0.0; 2]);
        u.resize(self.horizon, last);
        let drift = self.drift();
        let mut phi = vec![self.phi_hat()];
        for l in 0..self.horizon {
            phi.push(add3(
                add3(mat_vec3(&self.model.a_e, &phi[l]), b_e_u(&self.model, u[l])),
                drift,
            ));
        }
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
                phi_hat: self.phi_hat(),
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

    /// Step 7: the first input of the final plan (plus the independent compensation, clipped to
    /// U) through the inverse map and the actuator limits; then the observer steps with the u_e
    /// the limited command realises.
    pub fn finish_step(&mut self) -> StepOutput {
        if self.mode == ControlMode::Fallback {
            self.fallbacks += 1;
        }
        let first = self.u_plan.first().copied().unwrap_or([0.0; 2]);
        let u_e = match (self.cfg.controller, self.cfg.compensation, self.mode) {
            // IND MPC: compensation added to the MPC's first input.
            (
                ControllerKind::Mpc,
                Compensation::Independent,
                ControlMode::Mpc | ControlMode::Fallback,
            ) => {
                let c = self.compensation();
                self.clip([first[0] + c[0], first[1] + c[1]])
            }
            _ => self.clip(first),
        };
        let (v_v, w_v) = (self.model.v_v, self.model.w_v);
        let phi_hat = self.phi_hat();
        let f_hat = self.f_hat();
        let act = inverse_map(u_e, v_v, w_v, phi_hat[2], self.limits);
        let realised = realised_u_e(act.v, act.w, v_v, w_v, phi_hat[2]);
        match &mut self.observer {
            Observer::Die(d) => d.update(&self.model, &self.h_gain, realised, self.y_corr),
            Observer::Eso(e) => e.update(&self.model, self.y, realised),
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
            solve_time: 0.0,
            nash_rounds: self.rounds,
            fallbacks: self.fallbacks,
            late_plans: self.late_plans,
        };
        StepOutput {
            u_e,
            v: act.v,
            w: act.w,
            state,
        }
    }
}

fn mat_vec2(k: &Mat<f64>, x: &V3) -> V2 {
    [
        (0..3).map(|j| k[(0, j)] * x[j]).sum(),
        (0..3).map(|j| k[(1, j)] * x[j]).sum(),
    ]
}
