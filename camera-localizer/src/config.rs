//! The camera's files: the config (`camera.toml`), the intrinsics (a ROS `camera_info` YAML or
//! an OpenCV calibration YAML), the floor's reference tags (`floor.toml`) and the camera's pose
//! over the floor that `calibrate` writes (`extrinsics.toml`). Relative paths in the config are
//! relative to the config's folder. Every error names the file and the field.

use crate::detect::DetectorSettings;
use crate::model::{Extrinsics, Intrinsics};
use crate::render::Look;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A config error: the file, and what is wrong in it.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {why}")]
pub struct ConfigError {
    pub file: PathBuf,
    pub why: String,
}

fn err(file: &Path, why: impl Into<String>) -> ConfigError {
    ConfigError {
        file: file.to_owned(),
        why: why.into(),
    }
}

fn read(file: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(file).map_err(|e| err(file, e.to_string()))
}

/// One robot's tag (`[[robot]]`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RobotTag {
    /// The robot's id (the `pose` key).
    pub id: u16,
    /// The tag36h11 id on the robot.
    pub tag: u32,
    /// Width across the tag's black border, m.
    pub size: f64,
    /// Height of the tag's face over the floor, m.
    pub height: f64,
    /// The tag centre in the robot frame (x forward, y left), m.
    #[serde(default)]
    pub offset: [f64; 2],
    /// The tag's +x axis relative to the robot's x axis, rad. A tag printed by a tool whose
    /// layout is turned by 180 degrees from AprilRobotics' needs π here (see the book, docs/).
    #[serde(default)]
    pub yaw: f64,
    /// Radius of the robot's top plate (renderer only), m.
    #[serde(default = "plate_radius")]
    pub plate_radius: f64,
}

fn plate_radius() -> f64 {
    0.177
}

/// `[publish]`: what `run` publishes besides the poses.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Publish {
    /// Camera id in `<ns>/camera/<id>/image`.
    pub camera: u16,
    /// Seconds between two published images (0: none).
    pub image_period: f64,
    /// Integer downscale of the published image.
    pub image_downscale: u32,
    /// Fastest a robot can move, m/s: a pose further from the last one than this allows is a
    /// jump (an event; the pose is held back until it repeats).
    pub max_speed: f64,
    /// Frames a jumped-to position must repeat before it is believed.
    pub jump_confirm: u32,
}

impl Default for Publish {
    fn default() -> Self {
        Publish {
            camera: 0,
            image_period: 1.0,
            image_downscale: 2,
            max_speed: 1.5,
            jump_confirm: 3,
        }
    }
}

/// `[mount]`: the camera's true pose, for the renderer (a real camera's pose comes from
/// `calibrate`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    pub position: [f64; 3],
    pub look_at: [f64; 3],
    /// The world direction towards the top of the image.
    #[serde(default = "up")]
    pub up: [f64; 3],
}

fn up() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}

impl Mount {
    pub fn extrinsics(&self) -> Option<Extrinsics> {
        Extrinsics::look_at(
            Vector3::from(self.position),
            Vector3::from(self.look_at),
            Vector3::from(self.up),
        )
    }
}

/// `camera.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Intrinsics: ROS camera_info YAML or OpenCV YAML.
    pub intrinsics: PathBuf,
    /// The camera's pose over the floor, as `calibrate` writes it.
    pub extrinsics: PathBuf,
    /// The floor's reference tags.
    pub floor: PathBuf,
    #[serde(default)]
    pub detector: DetectorSettings,
    /// Largest relative deviation of a robot tag's mapped sides from its size; beyond it the
    /// detection is refused (a mis-decode or a wrong height).
    #[serde(default = "square_tolerance")]
    pub square_tolerance: f64,
    /// Largest RMS reprojection error of a floor tag that `calibrate` accepts, pixels.
    #[serde(default = "max_reprojection")]
    pub max_reprojection_px: f64,
    #[serde(default)]
    pub publish: Publish,
    pub mount: Option<Mount>,
    #[serde(default)]
    pub look: Look,
    #[serde(default, rename = "robot")]
    pub robots: Vec<RobotTag>,
}

fn square_tolerance() -> f64 {
    0.05
}

fn max_reprojection() -> f64 {
    1.0
}

/// A loaded config with its paths resolved.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub file: PathBuf,
    pub config: CameraConfig,
    pub intrinsics: Intrinsics,
    pub floor: Floor,
}

impl Loaded {
    pub fn extrinsics_path(&self) -> PathBuf {
        resolve(&self.file, &self.config.extrinsics)
    }

    /// The calibrated extrinsics (an error that says to run `calibrate` if they are missing).
    pub fn extrinsics(&self) -> Result<Extrinsics, ConfigError> {
        let p = self.extrinsics_path();
        if !p.exists() {
            return Err(err(
                &p,
                format!(
                    "no camera pose yet: run `camera-localizer calibrate --config {} --frames ...` first",
                    self.file.display()
                ),
            ));
        }
        Ok(Calibration::from_file(&p)?.extrinsics())
    }

    /// The mount's pose, for rendering.
    pub fn mount(&self) -> Result<Extrinsics, ConfigError> {
        self.config
            .mount
            .as_ref()
            .ok_or_else(|| {
                err(
                    &self.file,
                    "[mount]: missing (the renderer needs the camera's true pose)",
                )
            })?
            .extrinsics()
            .ok_or_else(|| {
                err(
                    &self.file,
                    "mount: position and look_at coincide, or up is along the view",
                )
            })
    }
}

fn resolve(config: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_owned()
    } else {
        config.parent().unwrap_or(Path::new(".")).join(p)
    }
}

impl CameraConfig {
    /// Reads and checks `camera.toml` and the files it names.
    pub fn load(file: &Path) -> Result<Loaded, ConfigError> {
        let config: CameraConfig =
            toml::from_str(&read(file)?).map_err(|e| err(file, e.to_string()))?;
        let intrinsics = load_intrinsics(&resolve(file, &config.intrinsics))?;
        let floor = Floor::from_file(&resolve(file, &config.floor))?;
        let mut seen = std::collections::BTreeSet::new();
        for (i, r) in config.robots.iter().enumerate() {
            let f = |why: String| err(file, format!("robot[{i}] (id {}): {why}", r.id));
            if r.tag as usize >= crate::tag36h11::CODES.len() {
                return Err(f(format!("tag = {}: tag36h11 has ids 0..587", r.tag)));
            }
            if !(r.size > 0.0 && r.size.is_finite()) {
                return Err(f(format!("size = {}: must be positive", r.size)));
            }
            if !(r.height >= 0.0 && r.height.is_finite()) {
                return Err(f(format!("height = {}: must be at least 0", r.height)));
            }
            let finite = [r.offset[0], r.offset[1], r.yaw, r.plate_radius]
                .iter()
                .all(|v| v.is_finite());
            if !finite || r.plate_radius <= 0.0 {
                return Err(f(
                    "offset, yaw must be finite and plate_radius positive".into()
                ));
            }
            if config.robots[..i].iter().any(|o| o.id == r.id) {
                return Err(f("id: two [[robot]] entries with the same robot id".into()));
            }
            if !seen.insert(r.tag) || floor.tags.iter().any(|t| t.id == r.tag) {
                return Err(f(format!(
                    "tag = {}: used twice (robot and floor tags need distinct ids)",
                    r.tag
                )));
            }
        }
        let pb = &config.publish;
        let checks: [(bool, &str); 8] = [
            (pb.image_downscale >= 1, "publish.image_downscale: must be at least 1"),
            (pb.image_period.is_finite() && pb.image_period >= 0.0, "publish.image_period: must be 0 (no images) or more seconds"),
            (pb.max_speed.is_finite() && pb.max_speed > 0.0, "publish.max_speed: must be a positive speed (m/s)"),
            (pb.jump_confirm >= 2, "publish.jump_confirm: must be at least 2 (with 1 a jump would be believed at once)"),
            (config.square_tolerance > 0.0 && config.square_tolerance < 1.0, "square_tolerance: must be in (0, 1)"),
            (config.max_reprojection_px.is_finite() && config.max_reprojection_px > 0.0, "max_reprojection_px: must be positive"),
            (config.detector.min_margin.is_finite(), "detector.min_margin: must be finite"),
            (config.detector.sigma.is_finite() && config.detector.sigma >= 0.0, "detector.sigma: must be 0 or more"),
        ];
        if let Some((_, why)) = checks.iter().find(|(ok, _)| !ok) {
            return Err(err(file, *why));
        }
        Ok(Loaded {
            file: file.to_owned(),
            config,
            intrinsics,
            floor,
        })
    }
}

/// One reference tag on the floor (`[[tag]]` of `floor.toml`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FloorTag {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    /// Direction of the tag's +x axis, rad.
    #[serde(default)]
    pub yaw: f64,
    pub size: f64,
    /// Height of its face (a tag on a block), m.
    #[serde(default)]
    pub height: f64,
}

/// `floor.toml`: the surveyed reference tags.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    #[serde(rename = "tag")]
    pub tags: Vec<FloorTag>,
}

impl Floor {
    pub fn from_file(file: &Path) -> Result<Floor, ConfigError> {
        let f: Floor = toml::from_str(&read(file)?).map_err(|e| err(file, e.to_string()))?;
        let mut seen = std::collections::BTreeSet::new();
        for (i, t) in f.tags.iter().enumerate() {
            if t.id as usize >= crate::tag36h11::CODES.len() || !seen.insert(t.id) {
                return Err(err(
                    file,
                    format!("tag[{i}]: id {} is out of tag36h11 or repeated", t.id),
                ));
            }
            if t.size.is_nan()
                || t.size <= 0.0
                || ![t.x, t.y, t.yaw, t.height].iter().all(|v| v.is_finite())
            {
                return Err(err(
                    file,
                    format!(
                        "tag[{i}] (id {}): size must be positive and x, y, yaw, height finite",
                        t.id
                    ),
                ));
            }
        }
        Ok(f)
    }
}

/// What `calibrate` writes (`extrinsics.toml`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// R of X_c = R X_w + t, by rows.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    /// The camera centre in the world (for reading; not used).
    pub camera_position: [f64; 3],
    /// RMS reprojection error over every floor corner, pixels.
    pub rms_px: f64,
    pub frames: usize,
    #[serde(rename = "tag")]
    pub tags: Vec<TagFit>,
}

/// Reprojection error of one floor tag.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct TagFit {
    pub id: u32,
    pub seen: usize,
    pub rms_px: f64,
    pub max_px: f64,
}

impl Calibration {
    pub fn from_file(file: &Path) -> Result<Calibration, ConfigError> {
        let c: Calibration = toml::from_str(&read(file)?).map_err(|e| err(file, e.to_string()))?;
        let r = Matrix3::from_fn(|i, j| c.rotation[i][j]);
        let finite = c
            .rotation
            .iter()
            .flatten()
            .chain(&c.translation)
            .all(|v| v.is_finite());
        if !finite
            || ((r * r.transpose()) - Matrix3::identity()).norm() > 1e-6
            || r.determinant() < 0.0
        {
            return Err(err(file, "rotation: not a rotation matrix"));
        }
        Ok(c)
    }

    pub fn extrinsics(&self) -> Extrinsics {
        Extrinsics {
            rotation: Matrix3::from_fn(|i, j| self.rotation[i][j]),
            translation: Vector3::from(self.translation),
        }
    }
}

/// Reads intrinsics from a ROS `camera_info` YAML (`image_width`, `camera_matrix.data`,
/// `distortion_model`, `distortion_coefficients.data`; also the ROS 2 message's `width`, `k`,
/// `d`) or an OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix` with `data`; keys
/// `camera_matrix`/`cameraMatrix`/`K` and `distortion_coefficients`/`distCoeffs`/`D`).
pub fn load_intrinsics(file: &Path) -> Result<Intrinsics, ConfigError> {
    parse_intrinsics(&read(file)?).map_err(|why| err(file, why))
}

/// `load_intrinsics` on text.
pub fn parse_intrinsics(text: &str) -> Result<Intrinsics, String> {
    // OpenCV writes "%YAML:1.0", which is not a valid YAML directive.
    let text: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("%YAML") {
                ""
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let v: serde_yaml::Value = serde_yaml::from_str(&text).map_err(|e| format!("not YAML: {e}"))?;
    let get = |names: &[&'static str]| -> Option<(&'static str, &serde_yaml::Value)> {
        names.iter().find_map(|n| v.get(*n).map(|x| (*n, x)))
    };
    let number = |names: &[&'static str]| -> Result<f64, String> {
        let (n, x) = get(names).ok_or_else(|| format!("missing `{}`", names[0]))?;
        x.as_f64().ok_or_else(|| format!("`{n}` is not a number"))
    };
    let matrix = |names: &[&'static str]| -> Result<Option<(String, Vec<f64>)>, String> {
        let Some((n, x)) = get(names) else {
            return Ok(None);
        };
        // A matrix is {rows, cols, data: [...]} (ROS 1, OpenCV) or a plain list (ROS 2).
        let data = x.get("data").unwrap_or(x);
        let seq = data
            .as_sequence()
            .ok_or_else(|| format!("`{n}` has no list of numbers"))?;
        let vals = seq
            .iter()
            .map(|e| e.as_f64())
            .collect::<Option<Vec<f64>>>()
            .ok_or_else(|| format!("`{n}`: every entry must be a number"))?;
        Ok(Some((n.to_owned(), vals)))
    };
    let width = number(&["image_width", "width"])?;
    let height = number(&["image_height", "height"])?;
    let (kn, k) = matrix(&["camera_matrix", "cameraMatrix", "K", "k"])?
        .ok_or("missing `camera_matrix` (3x3 K)")?;
    if k.len() != 9 {
        return Err(format!("`{kn}`: 9 entries expected, {} found", k.len()));
    }
    if let Some((_, model)) = get(&["distortion_model"]) {
        let m = model.as_str().unwrap_or("");
        if !["plumb_bob", "rational_polynomial", "radtan", ""].contains(&m) {
            return Err(format!(
                "distortion_model `{m}`: only plumb_bob (k1, k2, p1, p2, k3) is supported"
            ));
        }
    }
    let mut dist = [0.0; 5];
    if let Some((dn, d)) = matrix(&["distortion_coefficients", "distCoeffs", "D", "d"])? {
        if d.len() > 5 && d[5..].iter().any(|c| *c != 0.0) {
            return Err(format!(
                "`{dn}`: {} coefficients with k4..k6 or thin-prism terms set; only k1, k2, p1, p2, k3 are supported",
                d.len()
            ));
        }
        if !d.is_empty() && d.len() < 4 {
            return Err(format!(
                "`{dn}`: 4, 5 or 8 coefficients expected, {} found",
                d.len()
            ));
        }
        for (i, c) in d.iter().take(5).enumerate() {
            dist[i] = *c;
        }
    }
    if !k.iter().chain(&dist).all(|x| x.is_finite()) {
        return Err(format!(
            "`{kn}` or the distortion coefficients: every entry must be finite"
        ));
    }
    let ok = |x: f64| x.is_finite() && x > 0.0;
    if !(ok(width) && ok(height) && width.fract() == 0.0 && height.fract() == 0.0) {
        return Err(format!(
            "image size {width} x {height}: must be positive integers"
        ));
    }
    if !(ok(k[0]) && ok(k[4]))
        || k[1] != 0.0
        || k[3] != 0.0
        || k[6] != 0.0
        || k[7] != 0.0
        || k[8] != 1.0
    {
        return Err(format!(
            "`{kn}` = {k:?}: not [fx 0 cx; 0 fy cy; 0 0 1] with positive fx, fy (skew is not supported)"
        ));
    }
    Ok(Intrinsics {
        width: width as u32,
        height: height as u32,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        dist,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROS: &str = "image_width: 640\nimage_height: 480\ncamera_name: overhead\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500.0, 0.0, 320.5, 0.0, 501.0, 240.25, 0.0, 0.0, 1.0]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.2, 0.05, 0.001, -0.002, 0.0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n";

    const OPENCV: &str = "%YAML:1.0\n---\ncalibration_time: \"Tue Dec 15 2026\"\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 5.0e+02, 0., 3.205e+02, 0., 5.01e+02, 2.4025e+02, 0., 0.,\n       1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ -2.0e-01, 5.0e-02, 1.0e-03, -2.0e-03, 0. ]\navg_reprojection_error: 0.21\n";

    #[test]
    fn ros_and_opencv_yaml_give_the_same_intrinsics() {
        let a = parse_intrinsics(ROS).unwrap();
        let b = parse_intrinsics(OPENCV).unwrap();
        assert_eq!(a, b);
        assert_eq!((a.width, a.fx, a.cy, a.dist[1]), (640, 500.0, 240.25, 0.05));
        let ros2 = "width: 640\nheight: 480\ndistortion_model: plumb_bob\nd: [-0.2, 0.05, 0.001, -0.002, 0.0]\nk: [500.0, 0.0, 320.5, 0.0, 501.0, 240.25, 0.0, 0.0, 1.0]\n";
        assert_eq!(parse_intrinsics(ros2).unwrap(), a);
    }

    #[test]
    fn bad_intrinsics_name_the_field() {
        let e = parse_intrinsics(&ROS.replace("plumb_bob", "equidistant")).unwrap_err();
        assert!(e.contains("equidistant"), "{e}");
        let e =
            parse_intrinsics(&ROS.replace("501.0, 240.25, 0.0, 0.0, 1.0", "501.0")).unwrap_err();
        assert!(
            e.contains("camera_matrix") && e.contains("9 entries"),
            "{e}"
        );
        let e = parse_intrinsics("image_width: 640\n").unwrap_err();
        assert!(e.contains("image_height"), "{e}");
        let e = parse_intrinsics(&OPENCV.replace("5.0e-02", "zz")).unwrap_err();
        assert!(e.contains("distortion_coefficients"), "{e}");
    }
}
