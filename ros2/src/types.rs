//! The ROS 2 message types the stack publishes, as type descriptions (their `.msg` fields in
//! order), their type hashes by REP-2016's algorithm (RIHS01), their DDS names and their
//! `ros2msg` schema text for MCAP.

use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// A field's element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Base {
    Uint8,
    Byte,
    Int32,
    Uint32,
    Float64,
    String,
    /// Another message type, by its full name (`std_msgs/msg/Header`).
    Nested(&'static str),
}

impl Base {
    /// `type_description_interfaces/msg/FieldType`'s id of the element type.
    fn type_id(self) -> u32 {
        match self {
            Base::Nested(_) => 1,
            Base::Uint8 => 3,
            Base::Int32 => 6,
            Base::Uint32 => 7,
            Base::Float64 => 11,
            Base::Byte => 16,
            Base::String => 17,
        }
    }

    /// The name a `.msg` file gives it (nested types as `pkg/Type`).
    fn msg_name(self) -> String {
        match self {
            Base::Uint8 => "uint8".into(),
            Base::Byte => "byte".into(),
            Base::Int32 => "int32".into(),
            Base::Uint32 => "uint32".into(),
            Base::Float64 => "float64".into(),
            Base::String => "string".into(),
            Base::Nested(n) => n.replacen("/msg/", "/", 1),
        }
    }
}

/// One value, a fixed array of n, or an unbounded sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    One,
    Array(u64),
    Sequence,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub base: Base,
    pub shape: Shape,
}

/// A constant of a message (`byte OK=0`): in the schema text, not in the type hash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Constant {
    pub name: &'static str,
    pub base: Base,
    pub value: &'static str,
}

/// A message type's description: its full name and its fields in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeDescription {
    pub name: &'static str,
    pub fields: &'static [Field],
    pub constants: &'static [Constant],
}

const fn f(name: &'static str, base: Base) -> Field {
    Field {
        name,
        base,
        shape: Shape::One,
    }
}

const fn seq(name: &'static str, base: Base) -> Field {
    Field {
        name,
        base,
        shape: Shape::Sequence,
    }
}

const fn array(name: &'static str, base: Base, n: u64) -> Field {
    Field {
        name,
        base,
        shape: Shape::Array(n),
    }
}

const fn ty(name: &'static str, fields: &'static [Field]) -> TypeDescription {
    TypeDescription {
        name,
        fields,
        constants: &[],
    }
}

use Base::{Float64, Nested, String as Str};

pub const TIME: TypeDescription = ty(
    "builtin_interfaces/msg/Time",
    &[f("sec", Base::Int32), f("nanosec", Base::Uint32)],
);
pub const HEADER: TypeDescription = ty(
    "std_msgs/msg/Header",
    &[f("stamp", Nested(TIME.name)), f("frame_id", Str)],
);
pub const FLOAT64: TypeDescription = ty("std_msgs/msg/Float64", &[f("data", Float64)]);
pub const STRING: TypeDescription = ty("std_msgs/msg/String", &[f("data", Str)]);
pub const POINT: TypeDescription = ty(
    "geometry_msgs/msg/Point",
    &[f("x", Float64), f("y", Float64), f("z", Float64)],
);
pub const VECTOR3: TypeDescription = ty(
    "geometry_msgs/msg/Vector3",
    &[f("x", Float64), f("y", Float64), f("z", Float64)],
);
pub const QUATERNION: TypeDescription = ty(
    "geometry_msgs/msg/Quaternion",
    &[
        f("x", Float64),
        f("y", Float64),
        f("z", Float64),
        f("w", Float64),
    ],
);
pub const POSE: TypeDescription = ty(
    "geometry_msgs/msg/Pose",
    &[
        f("position", Nested(POINT.name)),
        f("orientation", Nested(QUATERNION.name)),
    ],
);
pub const POSE_STAMPED: TypeDescription = ty(
    "geometry_msgs/msg/PoseStamped",
    &[
        f("header", Nested(HEADER.name)),
        f("pose", Nested(POSE.name)),
    ],
);
pub const TWIST: TypeDescription = ty(
    "geometry_msgs/msg/Twist",
    &[
        f("linear", Nested(VECTOR3.name)),
        f("angular", Nested(VECTOR3.name)),
    ],
);
pub const POSE_WITH_COVARIANCE: TypeDescription = ty(
    "geometry_msgs/msg/PoseWithCovariance",
    &[
        f("pose", Nested(POSE.name)),
        array("covariance", Float64, 36),
    ],
);
pub const TWIST_WITH_COVARIANCE: TypeDescription = ty(
    "geometry_msgs/msg/TwistWithCovariance",
    &[
        f("twist", Nested(TWIST.name)),
        array("covariance", Float64, 36),
    ],
);
pub const ODOMETRY: TypeDescription = ty(
    "nav_msgs/msg/Odometry",
    &[
        f("header", Nested(HEADER.name)),
        f("child_frame_id", Str),
        f("pose", Nested(POSE_WITH_COVARIANCE.name)),
        f("twist", Nested(TWIST_WITH_COVARIANCE.name)),
    ],
);
pub const PATH: TypeDescription = ty(
    "nav_msgs/msg/Path",
    &[
        f("header", Nested(HEADER.name)),
        seq("poses", Nested(POSE_STAMPED.name)),
    ],
);
pub const TRANSFORM: TypeDescription = ty(
    "geometry_msgs/msg/Transform",
    &[
        f("translation", Nested(VECTOR3.name)),
        f("rotation", Nested(QUATERNION.name)),
    ],
);
pub const TRANSFORM_STAMPED: TypeDescription = ty(
    "geometry_msgs/msg/TransformStamped",
    &[
        f("header", Nested(HEADER.name)),
        f("child_frame_id", Str),
        f("transform", Nested(TRANSFORM.name)),
    ],
);
pub const TF_MESSAGE: TypeDescription = ty(
    "tf2_msgs/msg/TFMessage",
    &[seq("transforms", Nested(TRANSFORM_STAMPED.name))],
);
pub const KEY_VALUE: TypeDescription = ty(
    "diagnostic_msgs/msg/KeyValue",
    &[f("key", Str), f("value", Str)],
);
pub const DIAGNOSTIC_STATUS: TypeDescription = TypeDescription {
    name: "diagnostic_msgs/msg/DiagnosticStatus",
    fields: &[
        f("level", Base::Byte),
        f("name", Str),
        f("message", Str),
        f("hardware_id", Str),
        seq("values", Nested(KEY_VALUE.name)),
    ],
    constants: &[
        Constant {
            name: "OK",
            base: Base::Byte,
            value: "0",
        },
        Constant {
            name: "WARN",
            base: Base::Byte,
            value: "1",
        },
        Constant {
            name: "ERROR",
            base: Base::Byte,
            value: "2",
        },
        Constant {
            name: "STALE",
            base: Base::Byte,
            value: "3",
        },
    ],
};
pub const DIAGNOSTIC_ARRAY: TypeDescription = ty(
    "diagnostic_msgs/msg/DiagnosticArray",
    &[
        f("header", Nested(HEADER.name)),
        seq("status", Nested(DIAGNOSTIC_STATUS.name)),
    ],
);
pub const COMPRESSED_IMAGE: TypeDescription = ty(
    "sensor_msgs/msg/CompressedImage",
    &[
        f("header", Nested(HEADER.name)),
        f("format", Str),
        seq("data", Base::Uint8),
    ],
);

/// Every type described here.
pub const ALL: [TypeDescription; 21] = [
    TIME,
    HEADER,
    FLOAT64,
    STRING,
    POINT,
    VECTOR3,
    QUATERNION,
    POSE,
    POSE_STAMPED,
    TWIST,
    POSE_WITH_COVARIANCE,
    TWIST_WITH_COVARIANCE,
    ODOMETRY,
    PATH,
    TRANSFORM,
    TRANSFORM_STAMPED,
    TF_MESSAGE,
    KEY_VALUE,
    DIAGNOSTIC_STATUS,
    DIAGNOSTIC_ARRAY,
    COMPRESSED_IMAGE,
];

/// The description of a type by its full name.
pub fn description(name: &str) -> Option<&'static TypeDescription> {
    ALL.iter().find(|t| t.name == name)
}

impl TypeDescription {
    /// The type and every type it refers to, transitively, by name.
    fn closure(&'static self) -> BTreeMap<&'static str, &'static TypeDescription> {
        let mut seen = BTreeMap::new();
        let mut todo = vec![self];
        while let Some(t) = todo.pop() {
            if seen.insert(t.name, t).is_some() {
                continue;
            }
            for fl in t.fields {
                if let Base::Nested(n) = fl.base {
                    // Every nested name is one of ALL (test `every_nested_type_is_described`).
                    if let Some(d) = description(n) {
                        todo.push(d);
                    }
                }
            }
        }
        seen
    }

    /// REP-2016's hashable form: the JSON of the type description and its referenced type
    /// descriptions (sorted by name), without default values or comments, as Python's
    /// `json.dumps` writes it (separators `, ` and `: `), which rosidl hashes.
    pub fn hashable_json(&'static self) -> String {
        let one = |t: &TypeDescription| {
            let mut s = format!("{{\"type_name\": \"{}\", \"fields\": [", t.name);
            for (i, fl) in t.fields.iter().enumerate() {
                let (offset, capacity) = match fl.shape {
                    Shape::One => (0, 0),
                    Shape::Array(n) => (48, n),
                    Shape::Sequence => (144, 0),
                };
                let nested = match fl.base {
                    Base::Nested(n) => n,
                    _ => "",
                };
                let _ = write!(
                    s,
                    "{}{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {capacity}, \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}",
                    if i > 0 { ", " } else { "" },
                    fl.name,
                    offset + fl.base.type_id(),
                );
            }
            s + "]}"
        };
        let refs: Vec<String> = self
            .closure()
            .values()
            .filter(|t| t.name != self.name)
            .map(|t| one(t))
            .collect();
        format!(
            "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
            one(self),
            refs.join(", ")
        )
    }

    /// The RIHS01 type hash: `RIHS01_` and the SHA-256 of [`Self::hashable_json`] in hex.
    pub fn hash(&'static self) -> String {
        let digest = Sha256::digest(self.hashable_json().as_bytes());
        let mut s = String::from("RIHS01_");
        for b in digest {
            let _ = write!(s, "{b:02x}");
        }
        s
    }

    /// The DDS name rmw_zenoh puts in keys: `geometry_msgs::msg::dds_::PoseStamped_`.
    pub fn dds_name(&self) -> String {
        match self.name.rsplit_once('/') {
            Some((pkg, t)) => format!("{}::dds_::{t}_", pkg.replace('/', "::")),
            None => format!("{}_", self.name),
        }
    }

    /// The `.msg` text of this type alone: its constants, then its fields.
    fn msg_text(&self) -> String {
        let mut s = String::new();
        for c in self.constants {
            let _ = writeln!(s, "{} {}={}", c.base.msg_name(), c.name, c.value);
        }
        for fl in self.fields {
            let shape = match fl.shape {
                Shape::One => String::new(),
                Shape::Array(n) => format!("[{n}]"),
                Shape::Sequence => "[]".into(),
            };
            let _ = writeln!(s, "{}{shape} {}", fl.base.msg_name(), fl.name);
        }
        s
    }

    /// The MCAP `ros2msg` schema: the type's `.msg` text, then each type it refers to after a
    /// line of 80 `=` and `MSG: pkg/Type`, as rosbag2 writes it.
    pub fn ros2msg_schema(&'static self) -> String {
        let mut s = self.msg_text();
        for t in self.closure().values().filter(|t| t.name != self.name) {
            let _ = write!(
                s,
                "{}\nMSG: {}\n{}",
                "=".repeat(80),
                t.name.replacen("/msg/", "/", 1),
                t.msg_text()
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_nested_type_is_described() {
        for t in &ALL {
            for fl in t.fields {
                if let Base::Nested(n) = fl.base {
                    assert!(description(n).is_some(), "{}.{}: {n}", t.name, fl.name);
                }
            }
        }
    }

    #[test]
    fn dds_names_and_the_schema_text() {
        assert_eq!(
            POSE_STAMPED.dds_name(),
            "geometry_msgs::msg::dds_::PoseStamped_"
        );
        assert_eq!(TF_MESSAGE.dds_name(), "tf2_msgs::msg::dds_::TFMessage_");
        let sep = "=".repeat(80);
        assert_eq!(
            POSE_STAMPED.ros2msg_schema(),
            format!(
                "std_msgs/Header header\ngeometry_msgs/Pose pose\n\
                 {sep}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
                 {sep}\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
                 {sep}\nMSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n\
                 {sep}\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n\
                 {sep}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
            )
        );
        let d = DIAGNOSTIC_STATUS.ros2msg_schema();
        assert!(d.starts_with("byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\n"));
        assert!(ODOMETRY
            .ros2msg_schema()
            .contains("float64[36] covariance\n"));
        assert!(PATH
            .ros2msg_schema()
            .contains("geometry_msgs/PoseStamped[] poses\n"));
    }
}
