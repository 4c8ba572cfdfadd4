//! A dense 2-D flow field and Middlebury `.flo` I/O.

use crate::error::{Error, Result};
use ndarray::Array2;
use std::path::Path;

/// Dense displacement field: pixel (x, y) of image A moves to (x + u, y + v) in image B.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowField {
    /// Horizontal displacement (+x = columns), shape (height, width).
    pub u: Array2<f32>,
    /// Vertical displacement (+y = rows), shape (height, width).
    pub v: Array2<f32>,
}

const FLO_MAGIC: f32 = 202021.25;
/// Largest width or height accepted from a `.flo` header.
pub const MAX_FLO_DIM: usize = 1 << 15;

impl FlowField {
    /// A zero field of the given size.
    pub fn zeros(width: usize, height: usize) -> Self {
        FlowField {
            u: Array2::zeros((height, width)),
            v: Array2::zeros((height, width)),
        }
    }
    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.u.ncols()
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.u.nrows()
    }

    /// Reads a Middlebury `.flo` file.
    pub fn read_flo(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::Io {
            path: path.into(),
            source: e,
        })?;
        Self::parse_flo(&bytes, &path.display().to_string())
    }

    /// Parses the bytes of a Middlebury `.flo` file.
    pub fn from_flo_bytes(bytes: &[u8]) -> Result<Self> {
        Self::parse_flo(bytes, ".flo data")
    }

    /// Parses a `.flo` file's bytes; `what` names them in errors.
    fn parse_flo(bytes: &[u8], what: &str) -> Result<Self> {
        if bytes.len() < 12 {
            return Err(Error::format(
                what,
                "not a .flo file (shorter than its 12-byte header)",
            ));
        }
        let f = |i: usize| [bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]];
        if f32::from_le_bytes(f(0)) != FLO_MAGIC {
            return Err(Error::format(
                what,
                "not a .flo file (bad magic, expected 202021.25)",
            ));
        }
        let w = i32::from_le_bytes(f(4));
        let h = i32::from_le_bytes(f(8));
        if w <= 0 || h <= 0 || w as usize > MAX_FLO_DIM || h as usize > MAX_FLO_DIM {
            return Err(Error::format(
                what,
                format!(".flo size {w}x{h} out of range (expected 1..={MAX_FLO_DIM})"),
            ));
        }
        let (w, h) = (w as usize, h as usize);
        // The frame limits of every other input hold here too (before the field is allocated).
        crate::io::Limits::default().check(what, w, h)?;
        let need = 12 + w * h * 8;
        if bytes.len() < need {
            return Err(Error::format(
                what,
                format!(
                    "truncated .flo: {} bytes, {w}x{h} needs {need}",
                    bytes.len()
                ),
            ));
        }
        let mut out = FlowField::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                let o = 12 + (y * w + x) * 8;
                out.u[[y, x]] = f32::from_le_bytes(f(o));
                out.v[[y, x]] = f32::from_le_bytes(f(o + 4));
            }
        }
        Ok(out)
    }

    /// The bytes of a Middlebury `.flo` file.
    pub fn to_flo_bytes(&self) -> Vec<u8> {
        let (w, h) = (self.width(), self.height());
        let mut b = Vec::with_capacity(12 + w * h * 8);
        b.extend_from_slice(&FLO_MAGIC.to_le_bytes());
        b.extend_from_slice(&(w as i32).to_le_bytes());
        b.extend_from_slice(&(h as i32).to_le_bytes());
        for y in 0..h {
            for x in 0..w {
                b.extend_from_slice(&self.u[[y, x]].to_le_bytes());
                b.extend_from_slice(&self.v[[y, x]].to_le_bytes());
            }
        }
        b
    }

    /// Writes a Middlebury `.flo` file (via a temporary name, renamed when complete).
    pub fn write_flo(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("flo.partial");
        std::fs::write(&tmp, self.to_flo_bytes())
            .and_then(|_| std::fs::rename(&tmp, path))
            .map_err(|e| Error::Io {
                path: path.into(),
                source: e,
            })
    }
}
