//! The simulated stack through the real detector: the simulated bases' true poses are rendered
//! through the config's camera (`[mount]`, `[look]`) and localised like camera frames. At start
//! the camera is calibrated from a rendered frame of the bare floor, as a real one would be, so
//! the localiser never reads the mount.

use crate::calibrate::calibrate;
use crate::config::{Floor, Loaded, RobotTag};
use crate::detect::TagDetector;
use crate::frame::Gray;
use crate::model::Extrinsics;
use crate::pipeline::{Output, Pipeline};
use crate::render::{render, Look, Plate, Scene, TagObject};

/// The floor tags, and each robot's plate and tag at its pose (id, [x, y, θ]).
pub fn scene(floor: &Floor, robots: &[RobotTag], poses: &[(u16, [f64; 3])]) -> Scene {
    let mut s = Scene {
        plates: Vec::new(),
        tags: floor
            .tags
            .iter()
            .map(|t| TagObject {
                id: t.id,
                x: t.x,
                y: t.y,
                yaw: t.yaw,
                size: t.size,
                height: t.height,
            })
            .collect(),
    };
    for (id, [x, y, theta]) in poses {
        let Some(r) = robots.iter().find(|r| r.id == *id) else {
            continue;
        };
        let (sn, cs) = theta.sin_cos();
        // The plate sits a millimetre under the tag so that the tag is drawn over it.
        s.plates.push(Plate {
            x: *x,
            y: *y,
            radius: r.plate_radius,
            height: (r.height - 0.001).max(0.0),
        });
        s.tags.push(TagObject {
            id: r.tag,
            x: x + cs * r.offset[0] - sn * r.offset[1],
            y: y + sn * r.offset[0] + cs * r.offset[1],
            yaw: theta + r.yaw,
            size: r.size,
            height: r.height,
        });
    }
    s
}

/// Renders and localises the simulated robots.
#[derive(Debug)]
pub struct RenderedCamera {
    loaded: Loaded,
    mount: Extrinsics,
    look: Look,
    seed: u64,
    pub pipeline: Pipeline,
    /// RMS reprojection error of the start-up calibration, pixels.
    pub calibration_rms_px: f64,
}

impl RenderedCamera {
    pub fn new(loaded: Loaded, seed: u64) -> Result<RenderedCamera, String> {
        let mount = loaded.mount().map_err(|e| e.to_string())?;
        let look = loaded.config.look.clone();
        let mut det = crate::detect::for_camera(&loaded.config.detector, &loaded.intrinsics)?;
        let k = &loaded.intrinsics;
        let bare = render(k, &mount, &scene(&loaded.floor, &[], &[]), &look, seed)?;
        let cal = calibrate(
            k,
            &loaded.floor,
            &[det.detect(&bare)],
            loaded.config.max_reprojection_px,
        )
        .map_err(|e| format!("calibrating the rendered camera: {e}"))?;
        let pipeline = Pipeline::new(&loaded, cal.extrinsics(), Box::new(det));
        Ok(RenderedCamera {
            mount,
            look,
            seed,
            pipeline,
            calibration_rms_px: cal.rms_px,
            loaded,
        })
    }

    /// The config it renders with.
    pub fn config(&self) -> &Loaded {
        &self.loaded
    }

    /// Frame `k` at `t` seconds of the robots at `poses`: the image and what the localiser
    /// made of it.
    pub fn frame(
        &mut self,
        k: u64,
        t: f64,
        poses: &[(u16, [f64; 3])],
    ) -> Result<(Gray, Output), String> {
        let s = scene(&self.loaded.floor, &self.loaded.config.robots, poses);
        let seed = self.seed ^ k.wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let g = render(&self.loaded.intrinsics, &self.mount, &s, &self.look, seed)?;
        let out = self.pipeline.process(Some(t), &g);
        Ok((g, out))
    }
}
