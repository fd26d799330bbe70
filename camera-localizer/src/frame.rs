//! Frames and where they come from: image files (PNG, PGM, or a directory of them), raw 8-bit
//! grey frames of a given size on a byte stream (stdin: `ffmpeg ... -f rawvideo -pix_fmt gray -`),
//! or a V4L2 camera (feature `v4l2`). Each frame gets a number and a capture stamp.

use interfaces::Stamp;
use std::io::Read;
use std::path::{Path, PathBuf};

/// An 8-bit grey image, row by row without padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gray {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Gray {
    /// Encodes the image as PNG.
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        use image::ImageEncoder as _;
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(
                &self.data,
                self.width,
                self.height,
                image::ExtendedColorType::L8,
            )
            .map_err(|e| e.to_string())?;
        Ok(out)
    }

    /// The image shrunk by an integer `factor` (mean of each block).
    pub fn downscaled(&self, factor: u32) -> Gray {
        let f = factor.max(1);
        let (w, h) = (self.width / f, self.height / f);
        let mut data = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let mut sum = 0u32;
                for dy in 0..f {
                    let row = ((y * f + dy) * self.width + x * f) as usize;
                    sum += self.data[row..row + f as usize]
                        .iter()
                        .map(|&b| u32::from(b))
                        .sum::<u32>();
                }
                data.push((sum / (f * f)) as u8);
            }
        }
        Gray {
            width: w,
            height: h,
            data,
        }
    }
}

/// A frame with its number and capture stamp.
#[derive(Debug, Clone)]
pub struct Frame {
    pub number: u64,
    pub stamp: Stamp,
    /// The file it came from (file sources only).
    pub file: Option<PathBuf>,
    pub image: Gray,
}

/// Why a frame could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{file}: {why}")]
    File { file: PathBuf, why: String },
    #[error("frame {number} is truncated: {got} of {want} bytes")]
    Truncated {
        number: u64,
        got: usize,
        want: usize,
    },
    #[error("reading frame {number}: {why}")]
    Read { number: u64, why: String },
    #[error("{0}")]
    Device(String),
}

/// Reads an image file as grey (PNG or PNM/PGM).
pub fn read_image(path: &Path) -> Result<Gray, FrameError> {
    let img = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| FrameError::File {
            file: path.into(),
            why: e.to_string(),
        })?
        .decode()
        .map_err(|e| FrameError::File {
            file: path.into(),
            why: e.to_string(),
        })?
        .to_luma8();
    Ok(Gray {
        width: img.width(),
        height: img.height(),
        data: img.into_raw(),
    })
}

/// The image files named, a directory standing for its PNG/PGM/PNM files in name order.
pub fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>, FrameError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| FrameError::File {
                    file: p.clone(),
                    why: e.to_string(),
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|x| x.to_str())
                        .is_some_and(|x| ["png", "pgm", "pnm"].contains(&x.to_lowercase().as_str()))
                })
                .collect();
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// A source of frames.
pub trait FrameSource {
    /// The next frame; `None` at the end of the stream.
    fn next_frame(&mut self) -> Option<Result<Frame, FrameError>>;
}

/// Frames from image files, one per file.
#[derive(Debug)]
pub struct Files {
    files: std::vec::IntoIter<PathBuf>,
    number: u64,
}

impl Files {
    pub fn new(files: Vec<PathBuf>) -> Files {
        Files {
            files: files.into_iter(),
            number: 0,
        }
    }
}

impl FrameSource for Files {
    fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        let file = self.files.next()?;
        let number = self.number;
        self.number += 1;
        Some(read_image(&file).map(|image| Frame {
            number,
            stamp: interfaces::clock::system_stamp(),
            file: Some(file),
            image,
        }))
    }
}

/// Raw 8-bit grey frames of `width` × `height` bytes, back to back.
#[derive(Debug)]
pub struct Raw<R> {
    reader: R,
    width: u32,
    height: u32,
    number: u64,
    done: bool,
}

impl<R: Read> Raw<R> {
    pub fn new(reader: R, width: u32, height: u32) -> Raw<R> {
        Raw {
            reader,
            width,
            height,
            number: 0,
            done: false,
        }
    }
}

impl<R: Read> FrameSource for Raw<R> {
    fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        if self.done {
            return None;
        }
        let want = self.width as usize * self.height as usize;
        let mut buf = vec![0u8; want];
        let mut got = 0;
        while got < want {
            match self.reader.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(FrameError::Read {
                        number: self.number,
                        why: e.to_string(),
                    }));
                }
            }
        }
        let number = self.number;
        self.number += 1;
        if got < want {
            self.done = true;
            // The end of the stream between frames is the normal end.
            return (got > 0).then_some(Err(FrameError::Truncated { number, got, want }));
        }
        Some(Ok(Frame {
            number,
            stamp: interfaces::clock::system_stamp(),
            file: None,
            image: Gray {
                width: self.width,
                height: self.height,
                data: buf,
            },
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_frames_are_cut_at_their_size_and_a_short_tail_is_reported() {
        let bytes: Vec<u8> = (0..(3 * 4 * 2 + 5)).map(|i| i as u8).collect();
        let mut src = Raw::new(&bytes[..], 4, 3);
        let a = src.next_frame().unwrap().unwrap();
        let b = src.next_frame().unwrap().unwrap();
        assert_eq!(
            (a.number, a.image.data[0], b.number, b.image.data[0]),
            (0, 0, 1, 12)
        );
        match src.next_frame() {
            Some(Err(FrameError::Truncated {
                number: 2,
                got: 5,
                want: 12,
            })) => {}
            other => panic!("{other:?}"),
        }
        assert!(src.next_frame().is_none());
        // A stream ending on a frame boundary just ends.
        let mut src = Raw::new(&bytes[..12], 4, 3);
        assert!(src.next_frame().unwrap().is_ok());
        assert!(src.next_frame().is_none());
    }

    #[test]
    fn png_and_pgm_files_read_back_and_a_truncated_file_is_an_error() {
        let dir = std::env::temp_dir().join(format!("cam-frames-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let g = Gray {
            width: 5,
            height: 2,
            data: (0..10).map(|i| i * 20).collect(),
        };
        std::fs::write(dir.join("a.png"), g.to_png().unwrap()).unwrap();
        let mut pgm = b"P5\n5 2\n255\n".to_vec();
        pgm.extend(&g.data);
        std::fs::write(dir.join("b.pgm"), &pgm).unwrap();
        std::fs::write(dir.join("c.pgm"), &pgm[..pgm.len() - 3]).unwrap();
        std::fs::write(dir.join("notes.txt"), b"x").unwrap();
        let files = expand(std::slice::from_ref(&dir)).unwrap();
        assert_eq!(files.len(), 3);
        let mut src = Files::new(files);
        assert_eq!(src.next_frame().unwrap().unwrap().image, g);
        assert_eq!(src.next_frame().unwrap().unwrap().image, g);
        let err = src.next_frame().unwrap().unwrap_err().to_string();
        assert!(err.contains("c.pgm"), "{err}");
        assert!(src.next_frame().is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
