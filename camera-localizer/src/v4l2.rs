//! V4L2 capture (feature `v4l2`) with the `linuxvideo` crate: direct ioctls, no libclang or
//! libv4l. The camera is asked for grey (`GREY`) or YUYV frames at its current size; of YUYV
//! the Y plane is kept (the detector wants grey anyway, so no colour conversion is done).
//! Frames are stamped with the system clock when they are dequeued.

use crate::frame::{Frame, FrameError, FrameSource, Gray};
use linuxvideo::format::{Format, PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device};
use std::path::Path;

const GREY: PixelFormat = PixelFormat::from_fourcc(*b"GREY");

/// A streaming V4L2 camera.
pub struct Camera {
    stream: ReadStream,
    width: u32,
    height: u32,
    stride: u32,
    yuyv: bool,
    number: u64,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Camera({} x {})", self.width, self.height)
    }
}

impl Camera {
    pub fn open(path: &Path) -> Result<Camera, FrameError> {
        let dev = |e: std::io::Error| FrameError::Device(format!("{}: {e}", path.display()));
        let device = Device::open(path).map_err(dev)?;
        let Format::VideoCapture(current) = device.format(BufType::VIDEO_CAPTURE).map_err(dev)?
        else {
            return Err(FrameError::Device(format!(
                "{}: not a video capture device",
                path.display()
            )));
        };
        let want = if device
            .formats(BufType::VIDEO_CAPTURE)
            .filter_map(Result::ok)
            .any(|f| f.pixel_format() == GREY)
        {
            GREY
        } else {
            PixelFormat::YUYV
        };
        let capture = device
            .video_capture(PixFormat::new(current.width(), current.height(), want))
            .map_err(dev)?;
        let f = capture.format();
        let (width, height, stride) = (f.width(), f.height(), f.bytes_per_line());
        let yuyv = match f.pixel_format() {
            p if p == GREY => false,
            p if p == PixelFormat::YUYV => true,
            other => {
                return Err(FrameError::Device(format!(
                    "{}: the driver offers {other:?}, not GREY or YUYV",
                    path.display()
                )))
            }
        };
        let stream = capture.into_stream().map_err(dev)?;
        Ok(Camera {
            stream,
            width,
            height,
            stride,
            yuyv,
            number: 0,
        })
    }
}

impl FrameSource for Camera {
    fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        let (w, h, stride, yuyv) = (
            self.width as usize,
            self.height as usize,
            self.stride as usize,
            self.yuyv,
        );
        let number = self.number;
        let data = self.stream.dequeue(|buf| {
            let need = stride * (h - 1) + if yuyv { 2 * w } else { w };
            if buf.is_error() || buf.len() < need {
                return Err(std::io::Error::other(format!(
                    "a corrupt or short buffer ({} of {need} bytes)",
                    buf.len()
                )));
            }
            let mut out = Vec::with_capacity(w * h);
            for row in 0..h {
                let line = &buf[row * stride..];
                if yuyv {
                    out.extend(line[..2 * w].iter().step_by(2));
                } else {
                    out.extend_from_slice(&line[..w]);
                }
            }
            Ok(out)
        });
        self.number += 1;
        Some(
            data.map(|data| Frame {
                number,
                stamp: interfaces::clock::system_stamp(),
                file: None,
                image: Gray {
                    width: self.width,
                    height: self.height,
                    data,
                },
            })
            .map_err(|e| FrameError::Read {
                number,
                why: e.to_string(),
            }),
        )
    }
}
