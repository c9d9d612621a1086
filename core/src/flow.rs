//! Optical flow between consecutive frames, in pixels.
//!
//! Convention: for pixel centre (x, y) of frame t (x right, y down), `backward` (u, v) says the
//! same surface point is at (x + u, y + v) in frame t-1, `forward` at (x + u, y + v) in frame t+1.
//! On disk (`flow/NNNN.exr`, float): R, G = backward u, v; B, A = forward u, v. The Blender Vector
//! pass is converted to this convention by spade-datagen when it writes the files.

use crate::error::{Error, Result};
use std::path::Path;

#[derive(Clone, Debug, PartialEq)]
pub struct Flow {
    pub width: usize,
    pub height: usize,
    /// Per pixel, row-major: [backward u, backward v, forward u, forward v].
    pub data: Vec<[f32; 4]>,
}

impl Flow {
    pub fn zeros(width: usize, height: usize) -> Self {
        Flow {
            width,
            height,
            data: vec![[0.0; 4]; width * height],
        }
    }

    pub fn at(&self, x: usize, y: usize) -> [f32; 4] {
        self.data[y * self.width + x]
    }

    pub fn read(path: impl AsRef<Path>) -> Result<Flow> {
        use exr::prelude::read_first_rgba_layer_from_file;
        let path = path.as_ref();
        let img = read_first_rgba_layer_from_file(
            path,
            |res, _| Flow::zeros(res.width(), res.height()),
            |f: &mut Flow, pos, (r, g, b, a): (f32, f32, f32, f32)| {
                let w = f.width;
                f.data[pos.y() * w + pos.x()] = [r, g, b, a];
            },
        )
        .map_err(|e| Error::format(path, format!("not a readable flow OpenEXR file: {e}")))?;
        let flow = img.layer_data.channel_data.pixels;
        if let Some(i) = flow.data.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            let channel = flow.data[i].iter().position(|v| !v.is_finite()).unwrap();
            let value = flow.data[i][channel];
            return Err(Error::NonFinite {
                path: path.to_path_buf(),
                x: i % flow.width,
                y: i / flow.width,
                channel,
                value,
            });
        }
        Ok(flow)
    }

    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        use exr::prelude::write_rgba_file;
        let path = path.as_ref();
        let out = crate::atomic::AtomicPath::new(path)?;
        write_rgba_file(out.temp(), self.width, self.height, |x, y| {
            let p = self.at(x, y);
            (p[0], p[1], p[2], p[3])
        })
        .map_err(|e| Error::format(path, format!("cannot write flow OpenEXR: {e}")))?;
        out.commit().map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flow_round_trips_exactly() {
        let d = tempfile::tempdir().unwrap();
        let mut f = Flow::zeros(5, 3);
        for (i, p) in f.data.iter_mut().enumerate() {
            *p = [i as f32 * 0.5, -(i as f32), 1e3, -2.25];
        }
        let p = d.path().join("0001.exr");
        f.write(&p).unwrap();
        assert_eq!(Flow::read(&p).unwrap(), f);
    }
}
