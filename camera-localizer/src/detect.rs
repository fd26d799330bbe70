//! Tag detection behind a small trait: the AprilTag C library 3.2 (tag36h11), vendored and
//! built statically by `apriltag-sys`.

use crate::frame::Gray;

/// One detected tag: corners in pixels (OpenCV's convention, pixel centres at integers) in the
/// detector's order (see `tag`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TagDetection {
    pub id: u32,
    pub hamming: u32,
    pub margin: f32,
    pub corners: [[f64; 2]; 4],
}

/// A tag detector.
pub trait TagDetector {
    fn detect(&mut self, image: &Gray) -> Vec<TagDetection>;
}

/// Detector settings (`[detector]` of the camera config).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSettings {
    /// Quad detection on an image decimated by this factor (decoding stays at full
    /// resolution and the edges are refined on it).
    pub decimation: f32,
    pub threads: u8,
    /// Gaussian blur before quad detection, pixels (helps with noise).
    pub sigma: f32,
    pub refine_edges: bool,
    /// Bits the decoder may correct (0..=2); detections with more are dropped by the library.
    pub max_hamming: u32,
    /// Detections below this decision margin are dropped.
    pub min_margin: f32,
}

impl Default for DetectorSettings {
    fn default() -> Self {
        DetectorSettings {
            decimation: 1.0,
            threads: 1,
            sigma: 0.0,
            refine_edges: true,
            max_hamming: 0,
            min_margin: 20.0,
        }
    }
}

/// The AprilTag C detector.
#[derive(Debug)]
pub struct AprilTag {
    inner: apriltag::Detector,
    settings: DetectorSettings,
}

/// The library's pixel centres sit at half-integers (its corners of a pixel-aligned square come
/// out 0.5 px further right and down than OpenCV's); measured on rendered tags.
pub const LIBRARY_PIXEL_OFFSET: f64 = 0.5;

impl AprilTag {
    pub fn new(settings: &DetectorSettings) -> Result<AprilTag, String> {
        if settings.max_hamming > 2 {
            return Err(format!(
                "detector.max_hamming = {}: at most 2 (the library's tables grow fast)",
                settings.max_hamming
            ));
        }
        if settings.decimation.is_nan() || settings.decimation < 1.0 {
            return Err(format!(
                "detector.decimation = {}: must be at least 1",
                settings.decimation
            ));
        }
        let mut inner = apriltag::DetectorBuilder::new()
            .add_family_bits(apriltag::Family::tag_36h11(), settings.max_hamming as usize)
            .build()
            .map_err(|e| e.to_string())?;
        inner.set_decimation(settings.decimation);
        inner.set_thread_number(settings.threads.max(1));
        inner.set_sigma(settings.sigma);
        inner.set_refine_edges(settings.refine_edges);
        Ok(AprilTag {
            inner,
            settings: settings.clone(),
        })
    }
}

impl TagDetector for AprilTag {
    fn detect(&mut self, g: &Gray) -> Vec<TagDetection> {
        let (w, h) = (g.width as usize, g.height as usize);
        // The library's quad search needs a few pixels; a wrong buffer size is not an image.
        if w < 8 || h < 8 || g.data.len() != w * h {
            return Vec::new();
        }
        let Ok(mut img) = apriltag::Image::zeros_with_stride(w, h, w) else {
            return Vec::new();
        };
        img.as_slice_mut()[..w * h].copy_from_slice(&g.data);
        self.inner
            .detect(&img)
            .into_iter()
            .filter(|d| {
                d.hamming() as u32 <= self.settings.max_hamming
                    && d.decision_margin() >= self.settings.min_margin
            })
            .map(|d| TagDetection {
                id: d.id() as u32,
                hamming: d.hamming() as u32,
                margin: d.decision_margin(),
                corners: d
                    .corners()
                    .map(|[x, y]| [x - LIBRARY_PIXEL_OFFSET, y - LIBRARY_PIXEL_OFFSET]),
            })
            .collect()
    }
}

/// The stack's detector for a camera: AprilTag with the corners refined on the image
/// (`refine`).
pub fn for_camera(
    settings: &DetectorSettings,
    k: &crate::model::Intrinsics,
) -> Result<crate::refine::Refined<AprilTag>, String> {
    Ok(crate::refine::Refined {
        inner: AprilTag::new(settings)?,
        intrinsics: k.clone(),
    })
}
