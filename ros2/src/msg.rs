//! The ROS 2 messages the stack publishes, each written as CDR in its `.msg` field order
//! ([`crate::types`] holds the same fields for the type hash).

use crate::cdr::Writer;
use crate::types::{self, TypeDescription};

/// A message of a described type.
pub trait Message {
    const TYPE: &'static TypeDescription;
    /// Writes the fields, in order.
    fn write(&self, w: &mut Writer);
    /// The serialised message with its encapsulation header.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.write(&mut w);
        w.finish()
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// A time of `ns` nanoseconds since the epoch. Named choice: past 2038 the seconds
    /// saturate (ROS 2's `int32 sec`).
    pub fn from_nanos(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

impl Message for Time {
    const TYPE: &'static TypeDescription = &types::TIME;
    fn write(&self, w: &mut Writer) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Message for Header {
    const TYPE: &'static TypeDescription = &types::HEADER;
    fn write(&self, w: &mut Writer) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `std_msgs/msg/Float64`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Float64 {
    pub data: f64,
}

impl Message for Float64 {
    const TYPE: &'static TypeDescription = &types::FLOAT64;
    fn write(&self, w: &mut Writer) {
        w.f64(self.data);
    }
}

/// `geometry_msgs/msg/Point` (and, with the same fields, `Vector3`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Message for Point {
    const TYPE: &'static TypeDescription = &types::POINT;
    fn write(&self, w: &mut Writer) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Message for Vector3 {
    const TYPE: &'static TypeDescription = &types::VECTOR3;
    fn write(&self, w: &mut Writer) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity, as the `.msg` default `w = 1`.
    fn default() -> Self {
        Quaternion::from_yaw(0.0)
    }
}

impl Quaternion {
    /// A rotation by `yaw` about z (a planar heading).
    pub fn from_yaw(yaw: f64) -> Quaternion {
        let (s, c) = (yaw / 2.0).sin_cos();
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

impl Message for Quaternion {
    const TYPE: &'static TypeDescription = &types::QUATERNION;
    fn write(&self, w: &mut Writer) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
        w.f64(self.w);
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

impl Pose {
    /// A planar pose: (x, y) on the floor, heading `theta`.
    pub fn planar(x: f64, y: f64, theta: f64) -> Pose {
        Pose {
            position: Point { x, y, z: 0.0 },
            orientation: Quaternion::from_yaw(theta),
        }
    }
}

impl Message for Pose {
    const TYPE: &'static TypeDescription = &types::POSE;
    fn write(&self, w: &mut Writer) {
        self.position.write(w);
        self.orientation.write(w);
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

impl Message for PoseStamped {
    const TYPE: &'static TypeDescription = &types::POSE_STAMPED;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        self.pose.write(w);
    }
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

impl Twist {
    /// A unicycle's command: `v` forward (m/s), `w` about z (rad/s).
    pub fn unicycle(v: f64, w: f64) -> Twist {
        Twist {
            linear: Vector3 {
                x: v,
                ..Vector3::default()
            },
            angular: Vector3 {
                z: w,
                ..Vector3::default()
            },
        }
    }
}

impl Message for Twist {
    const TYPE: &'static TypeDescription = &types::TWIST;
    fn write(&self, w: &mut Writer) {
        self.linear.write(w);
        self.angular.write(w);
    }
}

/// `nav_msgs/msg/Odometry`; the covariances (row-major 6 x 6) are written as given.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: Pose,
    pub pose_covariance: [f64; 36],
    pub twist: Twist,
    pub twist_covariance: [f64; 36],
}

impl Message for Odometry {
    const TYPE: &'static TypeDescription = &types::ODOMETRY;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        self.pose.write(w);
        for c in self.pose_covariance {
            w.f64(c);
        }
        self.twist.write(w);
        for c in self.twist_covariance {
            w.f64(c);
        }
    }
}

/// `nav_msgs/msg/Path`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Path {
    pub header: Header,
    pub poses: Vec<PoseStamped>,
}

impl Message for Path {
    const TYPE: &'static TypeDescription = &types::PATH;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.len(self.poses.len());
        for p in &self.poses {
            p.write(w);
        }
    }
}

/// `geometry_msgs/msg/TransformStamped` (its `Transform` inline: translation, rotation).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

impl Message for TransformStamped {
    const TYPE: &'static TypeDescription = &types::TRANSFORM_STAMPED;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        self.translation.write(w);
        self.rotation.write(w);
    }
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

impl Message for TfMessage {
    const TYPE: &'static TypeDescription = &types::TF_MESSAGE;
    fn write(&self, w: &mut Writer) {
        w.len(self.transforms.len());
        for t in &self.transforms {
            t.write(w);
        }
    }
}

/// `diagnostic_msgs/msg/DiagnosticStatus`'s levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Level {
    Ok = 0,
    Warn = 1,
    Error = 2,
    Stale = 3,
}

/// `diagnostic_msgs/msg/DiagnosticStatus` (its `KeyValue`s as pairs).
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnosticStatus {
    pub level: Level,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<(String, String)>,
}

impl Message for DiagnosticStatus {
    const TYPE: &'static TypeDescription = &types::DIAGNOSTIC_STATUS;
    fn write(&self, w: &mut Writer) {
        w.u8(self.level as u8);
        w.string(&self.name);
        w.string(&self.message);
        w.string(&self.hardware_id);
        w.len(self.values.len());
        for (k, v) in &self.values {
            w.string(k);
            w.string(v);
        }
    }
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

impl Message for DiagnosticArray {
    const TYPE: &'static TypeDescription = &types::DIAGNOSTIC_ARRAY;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.len(self.status.len());
        for s in &self.status {
            s.write(w);
        }
    }
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CompressedImage {
    pub header: Header,
    /// `jpeg` or `png`.
    pub format: String,
    pub data: Vec<u8>,
}

impl Message for CompressedImage {
    const TYPE: &'static TypeDescription = &types::COMPRESSED_IMAGE;
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.format);
        w.bytes(&self.data);
    }
}
