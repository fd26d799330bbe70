//! The lockstep world: simulated clock, in-memory bus (every message still goes through the
//! real codec) and the plant of (2); one more driver of the controllers that the live service
//! runs (they own their virtual robots (1) and tracking errors (3)). Bit-for-bit repeatable: nothing here reads
//! a clock except the timing of each controller call, which is reported and never fed back.

use controller::certified::Certified;
use controller::online::nash::PlanBook;
use controller::online::node::{RobotController, StepOutput};
use interfaces::codec::{self, CodecError};
use interfaces::config::FaultStream;
use interfaces::config::{Method, NashStop, Scenario};
use interfaces::faults::{Delivery, Injector, MessageId};
use interfaces::keys::Stream;
use interfaces::msg::{
    Command, ControlMode, FaultEvent, FaultKind, FramePose, Plan, Pose, PoseFrame, SafetyAction,
    SolveStatus, StepTrace, TraceRound,
};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use plant::SimRobot;
use serde::{de::DeserializeOwned, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("building the controller of robot {robot}: {source}")]
    Build {
        robot: u16,
        #[source]
        source: controller::online::mpc::MpcError,
    },
    #[error("bus: {0}")]
    Bus(#[from] CodecError),
}

/// Whoever watches a lockstep run: progress output, benchmarks, recordings.
pub trait Watch {
    /// After every step's Nash rounds, before the robots move.
    fn step(&mut self, _k: u64, _ctrls: &[RobotController]) {}
    /// Whether `message` wants to be called (encoding costs nothing extra: every message goes
    /// through the codec anyway).
    fn wants_messages(&self) -> bool {
        false
    }
    /// Every message the live stack would publish for `robot` on `stream`, exactly as encoded on
    /// the wire, with the simulated receive time in ns. Includes one [`StepTrace`] per robot
    /// and step.
    fn message(&mut self, _robot: RobotId, _stream: Stream, _payload: &[u8], _time_ns: u64) {}
}

/// A watch that sees nothing.
#[derive(Debug)]
pub struct NoWatch;
impl Watch for NoWatch {}

/// A closure called after every step's Nash rounds.
struct OnStep<F>(F);

impl<F: FnMut(u64, &[RobotController])> Watch for OnStep<F> {
    fn step(&mut self, k: u64, ctrls: &[RobotController]) {
        (self.0)(k, ctrls)
    }
}

/// Sends a message over the in-memory bus and shows it to the watcher.
fn publish<T: Serialize + DeserializeOwned>(
    watch: &mut dyn Watch,
    robot: RobotId,
    stream: Stream,
    time_ns: u64,
    msg: &T,
) -> Result<T, CodecError> {
    let (bytes, msg) = wire(msg)?;
    show(watch, robot, stream, time_ns, &bytes);
    Ok(msg)
}

/// A message through the codec: its bytes and what a receiver decodes from them (the part of
/// [`publish`] that runs on the thread pool).
fn wire<T: Serialize + DeserializeOwned>(msg: &T) -> Result<(Vec<u8>, T), CodecError> {
    let bytes = codec::encode(msg)?;
    let decoded = codec::decode(&bytes)?;
    Ok((bytes, decoded))
}

/// The watcher's view of a message that went through [`wire`].
fn show(watch: &mut dyn Watch, robot: RobotId, stream: Stream, time_ns: u64, bytes: &[u8]) {
    if watch.wants_messages() {
        watch.message(robot, stream, bytes, time_ns);
    }
}

/// A step trace being filled in.
#[derive(Debug, Clone)]
struct Pending {
    warm_start: Plan,
    y_e: [f64; 3],
    pose: [f64; 3],
    reference: [f64; 3],
    rounds: Vec<TraceRound>,
}

/// Per-robot time series of a run, one entry per step.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RobotSeries {
    pub id: u16,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub theta: Vec<f64>,
    pub x_ref: Vec<f64>,
    pub y_ref: Vec<f64>,
    pub theta_ref: Vec<f64>,
    pub v: Vec<f64>,
    pub w: Vec<f64>,
    pub u_e1: Vec<f64>,
    pub u_e2: Vec<f64>,
    pub f_d: Vec<f64>,
    pub f_hat: Vec<f64>,
    pub x_e: Vec<f64>,
    pub y_e: Vec<f64>,
    pub theta_e: Vec<f64>,
    pub theta_e_hat: Vec<f64>,
    pub mode: Vec<ControlMode>,
    pub solver_status: Vec<SolveStatus>,
    pub nash_rounds: Vec<u32>,
    pub step_ms: Vec<f64>,
    /// Neighbours whose plan was late (lost, delayed) in the step.
    pub late_plans: Vec<u32>,
    /// Whether the robot's controller ran the step (not when its pose was lost or it was down).
    pub stepped: Vec<bool>,
    /// What the safety filter did to the step's command.
    pub safety: Vec<SafetyAction>,
}

impl RobotSeries {
    /// The controller's side of a step's row: the input u_e it chose and its state.
    pub fn push_step(&mut self, u_e: [f64; 2], s: &interfaces::msg::ControllerState) {
        self.u_e1.push(u_e[0]);
        self.u_e2.push(u_e[1]);
        self.f_hat.push(s.f_hat);
        self.x_e.push(s.phi_e[0]);
        self.y_e.push(s.phi_e[1]);
        self.theta_e.push(s.phi_e[2]);
        self.theta_e_hat.push(s.phi_hat[2]);
        self.mode.push(s.mode);
        self.solver_status.push(s.solver_status);
        self.nash_rounds.push(s.nash_rounds);
        self.safety.push(s.safety);
    }
}

/// A method's run.
#[derive(Debug, Clone, Serialize)]
pub struct Series {
    #[serde(rename = "E_f")]
    pub e_f: Vec<f64>,
    pub robots: Vec<RobotSeries>,
}

impl Series {
    /// The run as bits: E_f, every robot's pose, inputs, f_hat, Nash rounds and late plans (the
    /// step times aside), for comparing runs exactly.
    pub fn bits(&self) -> Vec<u64> {
        let mut v: Vec<u64> = self.e_f.iter().map(|x| x.to_bits()).collect();
        for r in &self.robots {
            v.extend(
                r.x.iter()
                    .chain(&r.y)
                    .chain(&r.theta)
                    .chain(&r.u_e1)
                    .chain(&r.u_e2)
                    .chain(&r.f_hat)
                    .map(|x| x.to_bits()),
            );
            v.extend(r.nash_rounds.iter().map(|&x| u64::from(x)));
            v.extend(r.late_plans.iter().map(|&x| u64::from(x)));
        }
        v
    }
}

/// The cores this process may use (1 if unknown).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

pub use controller::graph::formation_error;

/// Runs one method of Table I for `steps` steps. `on_step(k, controllers)` is called after every
/// step's Nash rounds, before the robots move (progress output, benchmarks).
pub fn run_method(
    s: &Scenario,
    d: &Certified,
    method: Method,
    steps: u64,
    on_step: impl FnMut(u64, &[RobotController]),
) -> Result<Series, RunError> {
    run_method_with(s, d, method, steps, &mut OnStep(on_step))
}

/// [`run_method`] shown to any [`Watch`] (a recording sees every message), on
/// [`default_threads`] threads.
pub fn run_method_with(
    s: &Scenario,
    d: &Certified,
    method: Method,
    steps: u64,
    watch: &mut dyn Watch,
) -> Result<Series, RunError> {
    let threads = default_threads(s.n_robots());
    run_method_on(s, d, method, steps, watch, threads)
}

/// Below this many robots a step takes less time than handing its phases to other threads
/// (measured with `fleet bench-scale`: two threads lose at 4 and 8 robots, gain up to 13 % at
/// 16 and 32 and 20 to 50 % from 64).
pub const PARALLEL_FROM_ROBOTS: usize = 16;

/// The threads a lockstep run uses by default: every core from [`PARALLEL_FROM_ROBOTS`] robots
/// on, else one.
pub fn default_threads(n_robots: usize) -> usize {
    if n_robots >= PARALLEL_FROM_ROBOTS {
        cores()
    } else {
        1
    }
}

/// Where a Nash round's solves run: on the calling thread, or on a pool of threads. Either way
/// each robot's solve sees the same inputs, so the run is bit for bit the same.
#[derive(Debug)]
enum Pool {
    Sequential,
    Threads(rayon::ThreadPool),
}

impl Pool {
    fn new(threads: usize) -> Pool {
        if threads <= 1 {
            return Pool::Sequential;
        }
        match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
            Ok(p) => Pool::Threads(p),
            // No threads to be had: the same run on this one.
            Err(_) => Pool::Sequential,
        }
    }

    /// `f(i, &mut items[i])` for every i, results in index order.
    fn map<T: Send, R: Send>(
        &self,
        items: &mut [T],
        f: impl Fn(usize, &mut T) -> R + Sync,
    ) -> Vec<R> {
        match self {
            Pool::Sequential => items.iter_mut().enumerate().map(|(i, t)| f(i, t)).collect(),
            Pool::Threads(p) => {
                use rayon::prelude::*;
                p.install(|| {
                    items
                        .par_iter_mut()
                        .enumerate()
                        .map(|(i, t)| f(i, t))
                        .collect()
                })
            }
        }
    }
}

/// [`run_method_with`] on `threads` threads (1: sequential). The Nash rounds' solves run in
/// parallel; the series is the same for every `threads` (test `parallel_runs_equal_sequential`).
pub fn run_method_on(
    s: &Scenario,
    d: &Certified,
    method: Method,
    steps: u64,
    watch: &mut dyn Watch,
    threads: usize,
) -> Result<Series, RunError> {
    let mut world = Lockstep::new(s, d, method, threads, watch.wants_messages())?;
    let mut e_f = Vec::with_capacity(steps as usize);
    for k in 0..steps {
        let thetas: Vec<f64> = world.robots.iter().map(|r| r.pose().theta).collect();
        e_f.push(formation_error(&d.topology, &thetas));
        world.step(k, watch)?;
    }
    Ok(Series {
        e_f,
        robots: world.series,
    })
}

/// The camera's sender.
const CAMERA: Sender = Sender {
    system: 0,
    component: Component::CameraLocalizer,
};

/// The lockstep world between its steps: the controllers, the plants, the network and the
/// bases, and the series being written.
struct Lockstep<'a> {
    s: &'a Scenario,
    d: &'a Certified,
    method: Method,
    pool: Pool,
    /// Whether the watch wants every message (traces, states, truth and fault events too).
    tracing: bool,
    ts: f64,
    n: usize,
    ctrls: Vec<RobotController>,
    /// Some controller filters its commands among the robots around (the camera's frames).
    filtering: bool,
    robots: Vec<SimRobot>,
    series: Vec<RobotSeries>,
    ids: Vec<RobotId>,
    neighbours: Vec<Vec<RobotId>>,
    index: BTreeMap<RobotId, usize>,
    net: Net,
    /// Each base's bridge: the newest command it has, and what its wheels do.
    bases: Vec<Base>,
}

/// One step between its phases, per robot.
struct StepState {
    k: u64,
    stamp: Stamp,
    /// Time in the controller's calls (ms).
    ms: Vec<f64>,
    /// Time in the Nash rounds (the solves, s), reported in the robot's state.
    solve_s: Vec<f64>,
    /// The controller is down (crashed).
    down: Vec<bool>,
    /// The robot steps: its pose came through and its controller runs.
    stepping: Vec<bool>,
    /// The step traces being filled in (when tracing).
    traces: Vec<Option<Pending>>,
    measured: Vec<[f64; 3]>,
    /// The camera's frame of every pose (safety filters).
    frame: Vec<FramePose>,
    /// The neighbours each robot waits for: those whose controller runs (a crashed one's
    /// liveliness token is gone, as in the live stack).
    awaited: Vec<Vec<RobotId>>,
    finals: Vec<Option<Plan>>,
    late: Vec<Vec<RobotId>>,
}

impl<'a> Lockstep<'a> {
    fn new(
        s: &'a Scenario,
        d: &'a Certified,
        method: Method,
        threads: usize,
        tracing: bool,
    ) -> Result<Lockstep<'a>, RunError> {
        let n = s.n_robots();
        let ts = s.sampling_period.get();
        let mut w = Lockstep {
            s,
            d,
            method,
            pool: Pool::new(threads),
            tracing,
            ts,
            n,
            ctrls: Vec::with_capacity(n),
            filtering: false,
            robots: (0..n).map(|i| SimRobot::of_scenario(s, i)).collect(),
            series: s
                .robots
                .iter()
                .map(|r| RobotSeries {
                    id: r.id.0,
                    ..RobotSeries::default()
                })
                .collect(),
            ids: s.robots.iter().map(|r| r.id).collect(),
            neighbours: Vec::new(),
            index: s.robot_index(),
            net: Net::new(Injector::of(s), n),
            bases: vec![
                Base {
                    ts,
                    ..Base::default()
                };
                n
            ],
        };
        for i in 0..n {
            let c = w.build(i)?;
            w.ctrls.push(c);
        }
        w.filtering = w.ctrls.iter().any(|c| c.has_safety_filter());
        w.neighbours = w
            .ctrls
            .iter()
            .map(|c| c.neighbours().iter().map(|nb| nb.id).collect())
            .collect();
        Ok(w)
    }

    fn build(&self, i: usize) -> Result<RobotController, RunError> {
        RobotController::new(self.s, self.d, self.method, i).map_err(|source| RunError::Build {
            robot: self.s.robots[i].id.0,
            source,
        })
    }

    /// One step of the world: faults, camera, step 3, the Nash rounds, step 7 and the plant.
    fn step(&mut self, k: u64, watch: &mut dyn Watch) -> Result<(), RunError> {
        let stamp = Stamp::of_step(k, self.ts);
        self.scheduled_faults(k, stamp, watch)?;
        self.net.arrive(k);
        let n = self.n;
        let down: Vec<bool> = self
            .ids
            .iter()
            .map(|&id| self.net.inj.controller_down(id, k))
            .collect();
        let (posted, frame) = self.camera(k, stamp, watch)?;
        let mut st = StepState {
            k,
            stamp,
            ms: vec![0.0; n],
            solve_s: vec![0.0; n],
            awaited: self
                .neighbours
                .iter()
                .map(|nb| {
                    nb.iter()
                        .copied()
                        .filter(|j| !down[self.index[j]])
                        .collect()
                })
                .collect(),
            down,
            stepping: vec![false; n],
            traces: vec![None; n],
            measured: vec![[0.0; 3]; n],
            frame,
            finals: vec![None; n],
            late: vec![Vec::new(); n],
        };
        self.begin(&mut st, &posted, watch)?;
        self.nash(&mut st, watch)?;
        watch.step(k, &self.ctrls);
        self.finish(&mut st, watch)?;
        if self.tracing {
            for ev in self.net.flush(k, stamp) {
                publish(watch, ev.robot, Stream::Fault, stamp.0, &ev)?;
            }
        } else {
            self.net.counts.clear();
        }
        Ok(())
    }

    /// Scheduled faults of the step: crashes and restarts act now.
    fn scheduled_faults(
        &mut self,
        k: u64,
        stamp: Stamp,
        watch: &mut dyn Watch,
    ) -> Result<(), RunError> {
        for f in self.net.inj.scheduled_at(k) {
            let Some(&i) = self.index.get(&f.robot) else {
                continue;
            };
            if f.kind == FaultKind::Restart {
                // A fresh process: the estimator from the scenario, no plans yet.
                self.ctrls[i] = self.build(i)?;
                self.net.books[i] = PlanBook::new();
            }
            if self.tracing {
                let ev = fault_event(f.robot, k, stamp, f.kind, f.detail);
                publish(watch, f.robot, Stream::Fault, stamp.0, &ev)?;
            }
        }
        Ok(())
    }

    /// The (simulated) camera of step k: the poses it gets through to each controller, and
    /// its frame of every pose it saw (for the safety filters, whatever their own links lose).
    fn camera(
        &mut self,
        k: u64,
        stamp: Stamp,
        watch: &mut dyn Watch,
    ) -> Result<(Vec<Option<Pose>>, Vec<FramePose>), RunError> {
        let mut posted: Vec<Option<Pose>> = vec![None; self.n];
        let mut seen: Vec<Pose> = Vec::new();
        for i in 0..self.n {
            let id = self.ids[i];
            let p = self.robots[i].pose();
            let true_pose = Pose {
                header: Header {
                    stamp,
                    seq: k,
                    sender: CAMERA,
                },
                robot: id,
                frame: k,
                x: p.x,
                y: p.y,
                theta: p.theta,
                quality: 1.0,
            };
            if self.tracing {
                // Robot i's bridge's truth, as its key says.
                let mut truth = true_pose.clone();
                truth.header.sender = Sender {
                    system: id.0,
                    component: Component::RobotBridge,
                };
                publish(watch, id, Stream::Truth, stamp.0, &truth)?;
            }
            if self.net.inj.camera_dropout(id, k) {
                continue;
            }
            if self.filtering {
                seen.push(true_pose.clone());
            }
            // CHOICE: a pose that is late at all misses its step (a newer frame is there when
            // it arrives, and a controller never steps back).
            if !self.net.pose_arrives(id, k) {
                continue;
            }
            posted[i] = Some(true_pose);
        }
        // The camera's frame of every pose, through the codec as the live camera sends it.
        let frame = if self.filtering {
            camera_frame(watch, k, stamp, CAMERA, &seen)?
        } else {
            Vec::new()
        };
        Ok((posted, frame))
    }

    /// Step 3: each controller whose pose came through takes its tracking error against its
    /// virtual robot and publishes its warm-start plan (on the pool). A robot whose pose is
    /// lost, or whose controller is down, does not step.
    fn begin(
        &mut self,
        st: &mut StepState,
        posted: &[Option<Pose>],
        watch: &mut dyn Watch,
    ) -> Result<(), RunError> {
        let (k, stamp, down) = (st.k, st.stamp, &st.down);
        let begun = self.pool.map(&mut self.ctrls, |i, c| {
            posted[i].as_ref().map(|true_pose| {
                let (pose_bytes, pose) = wire(true_pose)?;
                if down[i] {
                    return Ok((pose_bytes, None));
                }
                let t0 = Instant::now();
                let (y_e, plan) = c.begin_step(k, stamp, [pose.x, pose.y, pose.theta]);
                let dt = t0.elapsed().as_secs_f64();
                let reference = c.reference_at(k);
                let (plan_bytes, sent) = wire(&plan)?;
                Ok::<_, CodecError>((
                    pose_bytes,
                    Some((pose, y_e, plan, dt, reference, plan_bytes, sent)),
                ))
            })
        });
        for (i, begun) in begun.into_iter().enumerate() {
            let Some(begun) = begun else {
                continue;
            };
            let id = self.ids[i];
            let (pose_bytes, started) = begun?;
            show(watch, id, Stream::Pose, stamp.0, &pose_bytes);
            let Some((pose, y_e, plan, dt, reference, plan_bytes, sent)) = started else {
                continue;
            };
            st.stepping[i] = true;
            st.measured[i] = [pose.x, pose.y, pose.theta];
            st.ms[i] += dt * 1e3;
            if self.tracing {
                st.traces[i] = Some(Pending {
                    warm_start: plan,
                    y_e,
                    pose: [pose.x, pose.y, pose.theta],
                    reference,
                    rounds: Vec::new(),
                });
            }
            show(watch, id, Stream::Plan, stamp.0, &plan_bytes);
            self.net
                .send_plan(&self.neighbours[i], &self.index, &st.down, &sent);
        }
        Ok(())
    }

    /// Steps 4-6: Nash rounds. Each robot iterates with its neighbours' plans as the live
    /// service gets them (the same plan book picks them: round q uses round q-1, or the final
    /// plan of a neighbour that stopped) until it stops (the scenario's rule), then publishes
    /// its final plan. A plan that is not there (lost, delayed) is late, as at the live
    /// service's deadline: the round runs with the neighbour's newest plan of the step, else
    /// its last one shifted, and the robot stops iterating after it.
    fn nash(&mut self, st: &mut StepState, watch: &mut dyn Watch) -> Result<(), RunError> {
        let mut active = st.stepping.clone();
        for q in 1..=self.s.design.q_max {
            // CHOICE: every robot's inputs of round q are taken from the plan books as they
            // stand when the round starts, so the robots of a round are independent and run
            // in parallel; a late plan's replacement is the neighbour's newest plan filed
            // before the round (never one of the same round, whatever the robots' order).
            let mut inputs: Vec<Vec<Plan>> = vec![Vec::new(); self.n];
            let mut cut = vec![false; self.n];
            for i in (0..self.n).filter(|&i| active[i]) {
                let g = self.net.books[i].round_inputs(&st.awaited[i], &st.awaited[i], st.k, q);
                cut[i] = !g.late.is_empty();
                st.late[i].extend(g.late);
                inputs[i] = g.plans;
            }
            let changes = self.solve_round(st, q, &active, inputs, watch)?;
            let stop = self.stops(st, q, &active, &cut, &changes);
            let stopping: Vec<bool> = (0..self.n).map(|i| active[i] && stop[i]).collect();
            self.settle(st, &stopping, watch)?;
            for (a, s) in active.iter_mut().zip(&stopping) {
                *a &= !s;
            }
            if !active.iter().any(|a| *a) {
                break;
            }
        }
        for l in &mut st.late {
            l.sort();
            l.dedup();
        }
        Ok(())
    }

    /// Round q's solves of the active robots (on the pool), their plans sent; returns each
    /// robot's change ||u^q - u^{q-1}||.
    fn solve_round(
        &mut self,
        st: &mut StepState,
        q: u32,
        active: &[bool],
        inputs: Vec<Vec<Plan>>,
        watch: &mut dyn Watch,
    ) -> Result<Vec<f64>, RunError> {
        let mut changes = vec![0.0f64; self.n];
        let results = self.pool.map(&mut self.ctrls, |i, c| {
            active[i].then(|| {
                let t0 = Instant::now();
                let r = c.nash_round(q, &inputs[i]);
                let dt = t0.elapsed().as_secs_f64();
                wire(&r.plan).map(|w| (r, dt, w))
            })
        });
        for (i, (result, inputs)) in results.into_iter().zip(inputs).enumerate() {
            let Some(result) = result else {
                continue;
            };
            let (r, dt, (bytes, plan)) = result?;
            st.ms[i] += dt * 1e3;
            st.solve_s[i] += dt;
            changes[i] = r.change;
            if let Some(t) = st.traces[i].as_mut() {
                t.rounds.push(TraceRound {
                    q,
                    neighbours: inputs,
                    plan: r.plan.clone(),
                    change: r.change,
                });
            }
            // Filed after the round: the other robots' round q + 1 asks for these.
            show(watch, self.ids[i], Stream::Plan, st.stamp.0, &bytes);
            self.net
                .send_plan(&self.neighbours[i], &self.index, &st.down, &plan);
        }
        Ok(changes)
    }

    /// Which active robots stop after round q, by the scenario's rule: per neighbourhood (a
    /// robot cut by a late plan stops; a decision missing an answer is late and stops), or
    /// fleet-wide (every change at most kappa, or q_max).
    fn stops(
        &self,
        st: &mut StepState,
        q: u32,
        active: &[bool],
        cut: &[bool],
        changes: &[f64],
    ) -> Vec<bool> {
        match self.s.online.nash_stop {
            NashStop::Neighbourhood => (0..self.n)
                .map(|i| {
                    if !active[i] || cut[i] {
                        return active[i];
                    }
                    let d =
                        self.net.books[i].decision_inputs(&st.awaited[i], &st.awaited[i], st.k, q);
                    let missing = !d.late.is_empty();
                    st.late[i].extend(d.late);
                    missing || self.ctrls[i].stops_after(q, changes[i], &d.plans)
                })
                .collect(),
            NashStop::Fleet => {
                let kappa = self.s.design.kappa.get();
                let all = q >= self.s.design.q_max
                    || (0..self.n).all(|i| !active[i] || changes[i] <= kappa);
                (0..self.n).map(|i| active[i] && (all || cut[i])).collect()
            }
        }
    }

    /// The final plans of the robots that stop (on the pool), sent to their neighbours.
    fn settle(
        &mut self,
        st: &mut StepState,
        stopping: &[bool],
        watch: &mut dyn Watch,
    ) -> Result<(), RunError> {
        let done = self.pool.map(&mut self.ctrls, |i, c| {
            stopping[i].then(|| wire(&c.final_plan()))
        });
        for (i, done) in done.into_iter().enumerate() {
            let Some(done) = done else {
                continue;
            };
            let (bytes, done) = done?;
            show(watch, self.ids[i], Stream::Plan, st.stamp.0, &bytes);
            self.net
                .send_plan(&self.neighbours[i], &self.index, &st.down, &done);
            st.finals[i] = Some(done);
        }
        Ok(())
    }

    /// Step 7: the stepping controllers' commands to the bases (on the pool); each bridge
    /// applies its newest valid one and the plant moves one sample.
    fn finish(&mut self, st: &mut StepState, watch: &mut dyn Watch) -> Result<(), RunError> {
        let (k, ts, filtering) = (st.k, self.ts, self.filtering);
        let ids = &self.ids;
        let finished = self.pool.map(&mut self.ctrls, |i, c| {
            st.stepping[i].then(|| {
                let t0 = Instant::now();
                c.count_late_plans(st.late[i].len() as u64);
                let out = c.finish_step_among(
                    st.solve_s[i],
                    filtering.then(|| (st.measured[i], &st.frame[..])),
                );
                let dt = t0.elapsed().as_secs_f64();
                let cmd = Command {
                    header: out.state.header,
                    robot: ids[i],
                    step: k,
                    v: out.v,
                    w: out.w,
                    valid_until: Stamp::of_step(k + LOCKSTEP_VALIDITY, ts),
                    session: 0,
                };
                wire(&cmd).map(|w| (out, dt, w))
            })
        });
        for (i, finished) in finished.into_iter().enumerate() {
            let id = self.ids[i];
            let mut row = None;
            if let Some(finished) = finished {
                let (out, dt, (bytes, cmd)) = finished?;
                st.ms[i] += dt * 1e3;
                show(watch, id, Stream::Cmd, st.stamp.0, &bytes);
                self.net.send_cmd(i, id, cmd);
                if self.tracing {
                    self.trace(st, i, &out, watch)?;
                }
                row = Some(out);
            }
            self.move_robot(st, i, row);
        }
        Ok(())
    }

    /// Robot i's state and step trace of the step (when tracing).
    fn trace(
        &self,
        st: &mut StepState,
        i: usize,
        out: &StepOutput,
        watch: &mut dyn Watch,
    ) -> Result<(), RunError> {
        let id = self.ids[i];
        let stamp = st.stamp;
        publish(watch, id, Stream::State, stamp.0, &out.state)?;
        let (Some(p), Some(done)) = (st.traces[i].take(), st.finals[i].take()) else {
            return Ok(());
        };
        let t = StepTrace {
            header: out.state.header,
            robot: id,
            step: st.k,
            stamp,
            y_e: p.y_e,
            lead: [0.0; 3],
            latency: 0.0,
            pose: p.pose,
            reference: p.reference,
            warm_start: p.warm_start,
            rounds: p.rounds,
            done,
            late: st.late[i].clone(),
            v: out.v,
            w: out.w,
            u_e: out.u_e,
            state: out.state.clone(),
            around: out.safety.clone().map(|f| f.around).unwrap_or_default(),
        };
        publish(watch, id, Stream::Trace, stamp.0, &t)?;
        Ok(())
    }

    /// Robot i's bridge and plant: its newest command while valid, else zero (without its
    /// base link the base keeps its last wheel command until the firmware's timeout); the
    /// series' row of the step; the robot moves one sample.
    fn move_robot(&mut self, st: &StepState, i: usize, row: Option<StepOutput>) {
        let (k, id) = (st.k, self.ids[i]);
        let reference = self.ctrls[i].reference_at(k);
        let cmds = &mut self.net.cmds[i];
        let newest = cmds
            .iter()
            .filter(|(at, _)| *at <= k)
            .map(|(_, c)| c)
            .max_by_key(|c| c.step)
            .cloned();
        let link = !self.net.inj.base_link_down(id, k);
        let (v, w) = self.bases[i].wheels(k, st.stamp, newest.as_ref(), link);
        self.net.cmds[i]
            .retain(|(at, c)| *at > k || newest.as_ref().is_some_and(|n| c.step >= n.step));
        let f_d = self.robots[i].f_d(k);
        let p = self.robots[i].pose();
        let rs = &mut self.series[i];
        rs.x.push(p.x);
        rs.y.push(p.y);
        rs.theta.push(p.theta);
        rs.x_ref.push(reference[0]);
        rs.y_ref.push(reference[1]);
        rs.theta_ref.push(reference[2]);
        rs.v.push(v);
        rs.w.push(w);
        rs.f_d.push(f_d);
        rs.step_ms.push(st.ms[i]);
        rs.late_plans.push(st.late[i].len() as u32);
        rs.stepped.push(st.stepping[i]);
        match row {
            Some(out) => rs.push_step(out.u_e, &out.state),
            None => {
                // No step: the error against the virtual robot as it is, the estimate as the
                // (possibly stale) controller holds it.
                let c = &self.ctrls[i];
                let y =
                    controller::online::transform::tracking_error(reference, [p.x, p.y, p.theta]);
                rs.u_e1.push(0.0);
                rs.u_e2.push(0.0);
                rs.f_hat.push(c.f_hat());
                rs.x_e.push(y[0]);
                rs.y_e.push(y[1]);
                rs.theta_e.push(y[2]);
                rs.theta_e_hat.push(c.phi_hat()[2]);
                rs.mode.push(c.mode());
                rs.solver_status.push(SolveStatus::NotRun);
                rs.nash_rounds.push(0);
                rs.safety.push(SafetyAction::Off);
            }
        }
        self.robots[i].step(k, v, w);
    }
}

/// The camera's frame of every pose it saw at step k, through the codec as the live camera
/// sends it (and shown to the watcher).
fn camera_frame(
    watch: &mut dyn Watch,
    k: u64,
    stamp: Stamp,
    camera: Sender,
    seen: &[Pose],
) -> Result<Vec<FramePose>, CodecError> {
    let header = Header {
        stamp,
        seq: k,
        sender: camera,
    };
    let (bytes, f) = wire(&PoseFrame::of(header, k, seen))?;
    show(watch, RobotId(0), Stream::Poses, stamp.0, &bytes);
    Ok(f.poses)
}

/// A fault event of the lockstep world (sent as the fleet).
fn fault_event(
    robot: RobotId,
    k: u64,
    stamp: Stamp,
    kind: FaultKind,
    detail: String,
) -> FaultEvent {
    let header = Header {
        stamp,
        seq: k,
        sender: Sender {
            system: 0,
            component: Component::Fleet,
        },
    };
    FaultEvent::new(header, robot, kind, k, detail)
}

/// Lockstep commands stay valid for this many samples (the live controller's default
/// `--validity`).
const LOCKSTEP_VALIDITY: u64 = 2;

/// The Kobuki firmware's command timeout (about 5 s).
const FIRMWARE_TIMEOUT: f64 = 5.0;

/// One base and its bridge.
#[derive(Debug, Clone, Default)]
struct Base {
    /// The wheel command the base runs, and the step it got it.
    wheels: (f64, f64),
    since: u64,
    ts: f64,
}

impl Base {
    /// The (v, w) the base runs at step k.
    fn wheels(&mut self, k: u64, now: Stamp, newest: Option<&Command>, link: bool) -> (f64, f64) {
        if link {
            self.wheels = match newest {
                Some(c) if now < c.valid_until => (c.v, c.w),
                _ => (0.0, 0.0),
            };
            self.since = k;
        } else if (k.saturating_sub(self.since) as f64) * self.ts >= FIRMWARE_TIMEOUT {
            self.wheels = (0.0, 0.0);
        }
        self.wheels
    }
}

/// The lockstep network: each controller's plan book, the messages on their way, and what the
/// injector did this step (for events).
struct Net {
    inj: Injector,
    books: Vec<PlanBook>,
    /// (arrival step, receiver index, plan).
    held: Vec<(u64, usize, Plan)>,
    /// Per bridge: (arrival step, command).
    cmds: Vec<Vec<(u64, Command)>>,
    counts: BTreeMap<(RobotId, FaultStream, Option<RobotId>, FaultKind), u32>,
}

impl Net {
    fn new(inj: Injector, n: usize) -> Net {
        Net {
            inj,
            books: vec![PlanBook::new(); n],
            held: Vec::new(),
            cmds: vec![Vec::new(); n],
            counts: BTreeMap::new(),
        }
    }

    fn count(&mut self, to: RobotId, stream: FaultStream, from: Option<RobotId>, d: &Delivery) {
        for kind in d.kinds() {
            *self.counts.entry((to, stream, from, kind)).or_default() += 1;
        }
    }

    /// Step k begins: the books forget old steps, delayed plans arrive.
    fn arrive(&mut self, k: u64) {
        for b in &mut self.books {
            b.prune(k);
        }
        let (now, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.held)
            .into_iter()
            .partition(|(at, _, _)| *at <= k);
        self.held = later;
        for (_, i, p) in now {
            self.books[i].insert(p);
        }
    }

    /// Whether the pose of robot `id` of frame k arrives in its step.
    fn pose_arrives(&mut self, id: RobotId, k: u64) -> bool {
        let d = self.inj.deliver(&MessageId::pose(id, k));
        self.count(id, FaultStream::Pose, None, &d);
        d.copies.iter().any(|&c| self.inj.delay_steps(c) == 0)
    }

    /// A plan of robot `i` to each neighbour that runs.
    fn send_plan(
        &mut self,
        to: &[RobotId],
        index: &BTreeMap<RobotId, usize>,
        down: &[bool],
        p: &Plan,
    ) {
        for &j in to {
            let r = index[&j];
            if down[r] {
                continue;
            }
            let d = self
                .inj
                .deliver(&MessageId::plan(p.robot, j, p.step, p.round, p.done));
            self.count(j, FaultStream::Plan, Some(p.robot), &d);
            for &c in &d.copies {
                match self.inj.delay_steps(c) {
                    // Filed twice, used once: the book refuses a second (step, round, done).
                    0 => {
                        self.books[r].insert(p.clone());
                    }
                    late => self.held.push((p.step + late, r, p.clone())),
                }
            }
        }
    }

    /// Robot `i`'s command to its bridge.
    fn send_cmd(&mut self, i: usize, id: RobotId, c: Command) {
        let d = self.inj.deliver(&MessageId::cmd(id, c.step));
        self.count(id, FaultStream::Cmd, None, &d);
        for &delay in &d.copies {
            let at = c.step + self.inj.delay_steps(delay);
            self.cmds[i].push((at, c.clone()));
        }
    }

    /// The step's message faults, one event per receiver, stream, sender and kind.
    fn flush(&mut self, k: u64, stamp: Stamp) -> Vec<FaultEvent> {
        let counts = std::mem::take(&mut self.counts);
        counts
            .into_iter()
            .map(|((to, stream, from, kind), count)| {
                let what = match kind {
                    FaultKind::Lost => "lost",
                    FaultKind::Partitioned => "lost to a partition",
                    FaultKind::Delayed => "delayed",
                    FaultKind::Duplicated => "duplicated",
                    _ => "reordered",
                };
                let src = from.map_or(String::new(), |f| format!(" from robot {f}"));
                let detail = format!("{count} {} message(s){src} {what}", stream.as_str());
                fault_event(to, k, stamp, kind, detail).of_messages(stream.as_str(), from, count)
            })
            .collect()
    }
}
