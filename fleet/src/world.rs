//! The lockstep world: simulated clock, in-memory bus (every message still goes through the
//! real codec) and the plant of (2); one more driver of the controllers that the live service
//! runs (they own their virtual robots (1) and tracking errors (3)). Bit-for-bit repeatable: nothing here reads
//! a clock except the timing of each controller call, which is reported and never fed back.

use controller::certified::Certified;
use controller::graph::Topology;
use controller::online::nash::PlanBook;
use controller::online::node::RobotController;
use interfaces::angle::wrap;
use interfaces::codec::{self, CodecError};
use interfaces::config::{Method, NashStop, Scenario};
use interfaces::keys::Stream;
use interfaces::msg::{Command, ControlMode, Plan, Pose, SolveStatus, StepTrace, TraceRound};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use plant::SimRobot;
use serde::{de::DeserializeOwned, Serialize};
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
    let bytes = codec::encode(msg)?;
    if watch.wants_messages() {
        watch.message(robot, stream, &bytes, time_ns);
    }
    codec::decode(&bytes)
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
}

/// A method's run.
#[derive(Debug, Clone, Serialize)]
pub struct Series {
    #[serde(rename = "E_f")]
    pub e_f: Vec<f64>,
    pub robots: Vec<RobotSeries>,
}

/// E_f of Section IV-B: sqrt(sum_i (sum_j a_ij |theta_i - theta_j - theta^r_ij|)^2), angles wrapped.
pub fn formation_error(topology: &Topology, theta: &[f64]) -> f64 {
    let n = theta.len();
    let mut total = 0.0;
    for i in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            let a = topology.adjacency[(i, j)];
            if a != 0.0 {
                s += a * wrap(theta[i] - theta[j] - topology.theta_r[(i, j)]).abs();
            }
        }
        total += s * s;
    }
    total.sqrt()
}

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

/// [`run_method`] shown to any [`Watch`] (a recording sees every message).
pub fn run_method_with(
    s: &Scenario,
    d: &Certified,
    method: Method,
    steps: u64,
    watch: &mut dyn Watch,
) -> Result<Series, RunError> {
    let tracing = watch.wants_messages();
    let ts = s.sampling_period.get();
    let n = s.n_robots();
    let mut ctrls = Vec::with_capacity(n);
    for i in 0..n {
        ctrls.push(
            RobotController::new(s, d, method, i).map_err(|source| RunError::Build {
                robot: s.robots[i].id.0,
                source,
            })?,
        );
    }
    let mut robots: Vec<SimRobot> = (0..n).map(|i| SimRobot::of_scenario(s, i)).collect();
    let mut series: Vec<RobotSeries> = s
        .robots
        .iter()
        .map(|r| RobotSeries {
            id: r.id.0,
            ..RobotSeries::default()
        })
        .collect();
    let mut e_f = Vec::with_capacity(steps as usize);
    let kappa = s.design.kappa.get();
    let q_max = s.design.q_max;
    let camera = Sender {
        system: 0,
        component: Component::CameraLocalizer,
    };
    let bridge = Sender {
        system: 0,
        component: Component::RobotBridge,
    };

    for k in 0..steps {
        let stamp = Stamp::of_step(k, ts);
        let mut ms = vec![0.0f64; n];
        let thetas: Vec<f64> = robots.iter().map(|r| r.pose().theta).collect();
        e_f.push(formation_error(&d.topology, &thetas));

        // Step 3: poses from the (simulated) camera; each controller takes its tracking error
        // against its virtual robot and publishes its warm-start plan.
        let mut book = PlanBook::new();
        // Per robot: (warm start, y_e, pose, reference, rounds) until the step's outputs exist.
        let mut traces: Vec<Option<Pending>> = vec![None; n];
        for i in 0..n {
            let id = s.robots[i].id;
            let p = robots[i].pose();
            let true_pose = Pose {
                header: Header {
                    stamp,
                    seq: k,
                    sender: camera,
                },
                robot: id,
                frame: k,
                x: p.x,
                y: p.y,
                theta: p.theta,
                quality: 1.0,
            };
            if tracing {
                let truth = Pose {
                    header: Header {
                        sender: bridge,
                        ..true_pose.header
                    },
                    ..true_pose.clone()
                };
                publish(watch, id, Stream::Truth, stamp.0, &truth)?;
            }
            let pose = publish(watch, id, Stream::Pose, stamp.0, &true_pose)?;
            let t0 = Instant::now();
            let (y_e, plan) = ctrls[i].begin_step(k, stamp, [pose.x, pose.y, pose.theta]);
            ms[i] += t0.elapsed().as_secs_f64() * 1e3;
            if tracing {
                traces[i] = Some(Pending {
                    warm_start: plan.clone(),
                    y_e,
                    pose: [pose.x, pose.y, pose.theta],
                    reference: ctrls[i].reference_at(k),
                    rounds: Vec::new(),
                });
            }
            book.insert(publish(watch, id, Stream::Plan, stamp.0, &plan)?);
        }
        // Steps 4-6: Nash rounds. Each robot iterates with its neighbours' plans as the live
        // service gets them (the same plan book picks them: round q uses round q-1, or the
        // final plan of a neighbour that stopped) until it stops (the scenario's rule), then
        // publishes its final plan.
        let mut active = vec![true; n];
        let mut finals: Vec<Option<Plan>> = vec![None; n];
        let neighbours: Vec<Vec<RobotId>> = ctrls
            .iter()
            .map(|c| c.neighbours().iter().map(|nb| nb.id).collect())
            .collect();
        for q in 1..=q_max {
            let mut changes = vec![0.0f64; n];
            for i in (0..n).filter(|&i| active[i]) {
                let inputs: Vec<Plan> = neighbours[i]
                    .iter()
                    .filter_map(|&j| book.input_for_round(j, k, q).cloned())
                    .collect();
                let t0 = Instant::now();
                let r = ctrls[i].nash_round(q, &inputs);
                ms[i] += t0.elapsed().as_secs_f64() * 1e3;
                changes[i] = r.change;
                if let Some(t) = traces[i].as_mut() {
                    t.rounds.push(TraceRound {
                        q,
                        neighbours: inputs,
                        plan: r.plan.clone(),
                        change: r.change,
                    });
                }
                // Filed at once: the other robots' round q asks for round q - 1 plans.
                book.insert(publish(
                    watch,
                    s.robots[i].id,
                    Stream::Plan,
                    stamp.0,
                    &r.plan,
                )?);
            }
            let stop: Vec<bool> = match s.online.nash_stop {
                NashStop::Neighbourhood => (0..n)
                    .map(|i| {
                        let decision: Vec<Plan> = neighbours[i]
                            .iter()
                            .filter_map(|&j| book.for_decision(j, k, q).cloned())
                            .collect();
                        active[i] && ctrls[i].stops_after(q, changes[i], &decision)
                    })
                    .collect(),
                NashStop::Fleet => {
                    let all = q >= q_max || (0..n).all(|i| changes[i] <= kappa);
                    vec![all; n]
                }
            };
            let stopping: Vec<usize> = (0..n).filter(|&i| active[i] && stop[i]).collect();
            for i in stopping {
                let done = ctrls[i].final_plan();
                let done = publish(watch, s.robots[i].id, Stream::Plan, stamp.0, &done)?;
                book.insert(done.clone());
                finals[i] = Some(done);
                active[i] = false;
            }
            if !active.iter().any(|a| *a) {
                break;
            }
        }
        watch.step(k, &ctrls);
        // Step 7: commands to the bases; the plant moves one sample.
        for i in 0..n {
            let id = s.robots[i].id;
            let t0 = Instant::now();
            let out = ctrls[i].finish_step();
            ms[i] += t0.elapsed().as_secs_f64() * 1e3;
            let cmd = publish(
                watch,
                id,
                Stream::Cmd,
                stamp.0,
                &Command {
                    header: out.state.header,
                    robot: id,
                    step: k,
                    v: out.v,
                    w: out.w,
                    valid_until: Stamp::of_step(k + 1, ts),
                },
            )?;
            let reference = ctrls[i].reference_at(k);
            if tracing {
                publish(watch, id, Stream::State, stamp.0, &out.state)?;
                if let (Some(p), Some(done)) = (traces[i].take(), finals[i].take()) {
                    let t = StepTrace {
                        header: out.state.header,
                        robot: id,
                        step: k,
                        stamp,
                        y_e: p.y_e,
                        pose: p.pose,
                        reference: p.reference,
                        warm_start: p.warm_start,
                        rounds: p.rounds,
                        done,
                        late: Vec::new(),
                        v: out.v,
                        w: out.w,
                        u_e: out.u_e,
                        state: out.state.clone(),
                    };
                    publish(watch, id, Stream::Trace, stamp.0, &t)?;
                }
            }
            let f_d = robots[i].f_d(k);
            let st = &out.state;
            let rs = &mut series[i];
            let p = robots[i].pose();
            rs.x.push(p.x);
            rs.y.push(p.y);
            rs.theta.push(p.theta);
            rs.x_ref.push(reference[0]);
            rs.y_ref.push(reference[1]);
            rs.theta_ref.push(reference[2]);
            rs.v.push(cmd.v);
            rs.w.push(cmd.w);
            rs.u_e1.push(out.u_e[0]);
            rs.u_e2.push(out.u_e[1]);
            rs.f_d.push(f_d);
            rs.f_hat.push(st.f_hat);
            rs.x_e.push(st.phi_e[0]);
            rs.y_e.push(st.phi_e[1]);
            rs.theta_e.push(st.phi_e[2]);
            rs.theta_e_hat.push(st.phi_hat[2]);
            rs.mode.push(st.mode);
            rs.solver_status.push(st.solver_status);
            rs.nash_rounds.push(st.nash_rounds);
            rs.step_ms.push(ms[i]);
            robots[i].step(k, cmd.v, cmd.w);
        }
    }
    Ok(Series {
        e_f,
        robots: series,
    })
}
