//! One frame through the localiser: detect, gate, locate, hold back jumps, and say what changed
//! (a robot lost or back, a duplicate tag, a bad quad, a jump). The same for files, stdin, a
//! camera and the rendered simulation. Times come in as values.

use crate::config::{Floor, Loaded, RobotTag};
use crate::detect::{TagDetection, TagDetector};
use crate::frame::Gray;
use crate::locate::{locate, Finding, JumpGate, RobotPose};
use crate::model::{Extrinsics, Intrinsics};
use interfaces::msg::{CameraEventKind, TagOutline};
use interfaces::RobotId;
use std::collections::BTreeMap;

/// What one frame gave.
#[derive(Debug, Clone, Default)]
pub struct Output {
    pub poses: Vec<RobotPose>,
    /// Changes worth an event: (robot, kind, detail). A robot that stays missing is reported
    /// once, when it goes missing.
    pub events: Vec<(u16, CameraEventKind, String)>,
    /// Every finding of the frame (for counters and `locate`).
    pub findings: Vec<Finding>,
    pub detections: Vec<TagDetection>,
}

/// The localiser's state across frames.
pub struct Pipeline {
    pub intrinsics: Intrinsics,
    pub extrinsics: Extrinsics,
    robots: Vec<RobotTag>,
    floor: Floor,
    square_tolerance: f64,
    detector: Box<dyn TagDetector>,
    gate: JumpGate,
    /// robot -> the kind of its last trouble (None: fine)
    trouble: BTreeMap<u16, Option<CameraEventKind>>,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("robots", &self.robots.len())
            .finish()
    }
}

impl Pipeline {
    pub fn new(
        loaded: &Loaded,
        extrinsics: Extrinsics,
        detector: Box<dyn TagDetector>,
    ) -> Pipeline {
        let c = &loaded.config;
        Pipeline {
            intrinsics: loaded.intrinsics.clone(),
            extrinsics,
            robots: c.robots.clone(),
            floor: loaded.floor.clone(),
            square_tolerance: c.square_tolerance,
            detector,
            gate: JumpGate::new(c.publish.max_speed, c.publish.jump_confirm),
            trouble: BTreeMap::new(),
        }
    }

    /// Runs the detector on a frame (for calibration).
    pub fn detect(&mut self, image: &Gray) -> Vec<TagDetection> {
        self.detector.detect(image)
    }

    /// Localises the robots in the frame captured at `t` seconds; with `t` None (frames whose
    /// capture times are unknown) no pose is held back as a jump.
    pub fn process(&mut self, t: Option<f64>, image: &Gray) -> Output {
        let detections = self.detector.detect(image);
        let mut located = locate(
            &self.intrinsics,
            &self.extrinsics,
            &self.robots,
            &detections,
            self.square_tolerance,
        );
        let mut poses = Vec::new();
        for p in located.poses.drain(..) {
            match t.map_or(Ok(()), |t| self.gate.admit(t, &p)) {
                Ok(()) => poses.push(p),
                Err(f) => located.findings.push(f),
            }
        }
        let mut events = Vec::new();
        for r in &self.robots {
            let now = located
                .findings
                .iter()
                .find(|f| f.robot() == r.id)
                .map(|f| {
                    (
                        match f {
                            Finding::NotSeen { .. } => CameraEventKind::NotSeen,
                            Finding::Duplicate { .. } => CameraEventKind::Duplicate,
                            Finding::NotSquare { .. } => CameraEventKind::NotSquare,
                            Finding::Jump { .. } => CameraEventKind::Jump,
                        },
                        f.describe(),
                    )
                });
            let before = self.trouble.get(&r.id).copied().flatten();
            match (&now, before) {
                (Some((k, d)), b) if b != Some(*k) => events.push((r.id, *k, d.clone())),
                (None, Some(_)) => events.push((
                    r.id,
                    CameraEventKind::Seen,
                    format!("robot {} seen again", r.id),
                )),
                _ => {}
            }
            self.trouble.insert(r.id, now.map(|n| n.0));
        }
        Output {
            poses,
            events,
            findings: located.findings,
            detections,
        }
    }

    /// The detections as outlines in an image downscaled by `downscale`.
    pub fn outlines(&self, detections: &[TagDetection], downscale: u32) -> Vec<TagOutline> {
        let f = f64::from(downscale.max(1));
        detections
            .iter()
            .map(|d| TagOutline {
                id: d.id,
                robot: self
                    .robots
                    .iter()
                    .find(|r| r.tag == d.id)
                    .map(|r| RobotId(r.id)),
                // Pixel centres at integers in both images: c' = (c + 0.5) / f − 0.5.
                corners: d
                    .corners
                    .map(|[x, y]| [(x + 0.5) / f - 0.5, (y + 0.5) / f - 0.5]),
            })
            .collect()
    }

    /// Whether `id` is a floor reference tag.
    pub fn is_floor_tag(&self, id: u32) -> bool {
        self.floor.tags.iter().any(|t| t.id == id)
    }
}

/// The camera's sender (system 0).
pub const SENDER: interfaces::Sender = interfaces::Sender {
    system: 0,
    component: interfaces::Component::CameraLocalizer,
};

fn header(stamp: interfaces::Stamp) -> interfaces::Header {
    interfaces::Header {
        stamp,
        seq: 0,
        sender: SENDER,
    }
}

impl Output {
    /// The poses as `pose` messages of frame `frame` (sequence numbers are the publisher's).
    pub fn pose_messages(
        &self,
        frame: u64,
        stamp: interfaces::Stamp,
    ) -> Vec<interfaces::msg::Pose> {
        self.poses
            .iter()
            .map(|p| interfaces::msg::Pose {
                header: header(stamp),
                robot: RobotId(p.robot),
                frame,
                x: p.x,
                y: p.y,
                theta: p.theta,
                quality: p.quality,
            })
            .collect()
    }

    /// The events as `camera/event` messages.
    pub fn event_messages(
        &self,
        frame: u64,
        stamp: interfaces::Stamp,
    ) -> Vec<interfaces::msg::CameraEvent> {
        self.events
            .iter()
            .map(|(robot, kind, detail)| interfaces::msg::CameraEvent {
                header: header(stamp),
                robot: RobotId(*robot),
                kind: *kind,
                frame,
                detail: detail.clone(),
            })
            .collect()
    }
}

impl Pipeline {
    /// The frame downscaled, as PNG, with this frame's detections.
    pub fn image_message(
        &self,
        image: &Gray,
        out: &Output,
        frame: u64,
        stamp: interfaces::Stamp,
        camera: u16,
        downscale: u32,
    ) -> Result<interfaces::msg::CameraImage, String> {
        let small = image.downscaled(downscale);
        Ok(interfaces::msg::CameraImage {
            header: header(stamp),
            timestamp: stamp.into(),
            frame_id: format!("camera/{camera}"),
            format: "png".into(),
            data: interfaces::msg::CameraImage::encode_data(&small.to_png()?),
            frame,
            width: small.width,
            height: small.height,
            downscale,
            tags: self.outlines(&out.detections, downscale),
        })
    }
}

/// When the next image is due: one every `period` seconds of frame time (0: never).
#[derive(Debug, Clone)]
pub struct ImageClock {
    period: f64,
    last: Option<f64>,
}

impl ImageClock {
    pub fn new(period: f64) -> ImageClock {
        ImageClock { period, last: None }
    }

    pub fn due(&mut self, t: f64) -> bool {
        if self.period.is_nan() || self.period <= 0.0 {
            return false;
        }
        if self.last.is_some_and(|l| t - l < self.period && t >= l) {
            return false;
        }
        self.last = Some(t);
        true
    }
}
