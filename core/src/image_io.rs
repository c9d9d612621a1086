//! Single images: PNG (8 and 16 bit), JPEG (read), OpenEXR (half and float).

use crate::atomic::AtomicPath;
use crate::error::{Error, Result};
use crate::frame::Frame;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PngDepth {
    Eight,
    Sixteen,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    Half,
    Float,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageKind {
    Png,
    Jpeg,
    Exr,
}

impl ImageKind {
    pub fn of(path: &Path) -> Option<ImageKind> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(ImageKind::Png),
            "jpg" | "jpeg" => Some(ImageKind::Jpeg),
            "exr" => Some(ImageKind::Exr),
            _ => None,
        }
    }
}

/// Read any supported image. PNG/JPEG give sRGB-encoded values in [0, 1]; EXR gives its stored
/// (usually linear) values and is refused if any sample is NaN or infinite.
pub fn read_image(path: impl AsRef<Path>) -> Result<Frame> {
    let path = path.as_ref();
    match ImageKind::of(path) {
        Some(ImageKind::Exr) => read_exr(path),
        Some(_) => read_raster(path),
        None => Err(Error::format(path, "unknown image extension (expected .png, .jpg, .jpeg or .exr)")),
    }
}

/// Width and height from the file header, without decoding pixels.
pub fn image_dims(path: impl AsRef<Path>) -> Result<(usize, usize)> {
    let path = path.as_ref();
    match ImageKind::of(path) {
        Some(ImageKind::Exr) => {
            let meta = exr::meta::MetaData::read_from_file(path, false)
                .map_err(|e| Error::format(path, format!("not a readable OpenEXR file: {e}")))?;
            let h = meta
                .headers
                .first()
                .ok_or_else(|| Error::format(path, "OpenEXR file has no layers"))?;
            Ok((h.layer_size.width(), h.layer_size.height()))
        }
        _ => {
            let (w, h) = image::image_dimensions(path).map_err(|e| Error::format(path, format!("not a readable image: {e}")))?;
            Ok((w as usize, h as usize))
        }
    }
}

/// A PNG or JPEG reader, its format guessed from the content.
fn reader(path: &Path) -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>> {
    image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))
}

fn read_raster(path: &Path) -> Result<Frame> {
    let img = reader(path)?
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let is16 = matches!(
        img.color(),
        image::ColorType::L16 | image::ColorType::La16 | image::ColorType::Rgb16 | image::ColorType::Rgba16
    );
    if is16 {
        Frame::from_rgb16(w, h, img.to_rgb16().as_raw())
    } else {
        Frame::from_rgb8(w, h, img.to_rgb8().as_raw())
    }
}

/// What a PNG or JPEG holds beyond 8-bit RGB, from its header: (16-bit samples, an alpha channel).
pub fn raster_format(path: impl AsRef<Path>) -> Result<(bool, bool)> {
    use image::ImageDecoder;
    let path = path.as_ref();
    let dec = reader(path)?
        .into_decoder()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))?;
    let c = dec.color_type();
    Ok((c.bytes_per_pixel() / c.channel_count().max(1) >= 2, c.has_alpha()))
}

/// The alpha channel of a PNG, in [0, 1], row-major; `None` when it has none.
pub fn read_alpha(path: impl AsRef<Path>) -> Result<Option<Vec<f32>>> {
    let path = path.as_ref();
    let img = reader(path)?
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))?;
    if !img.color().has_alpha() {
        return Ok(None);
    }
    Ok(Some(img.to_rgba32f().pixels().map(|p| p.0[3]).collect()))
}

/// Write a PNG atomically. Values are clamped to [0, 1] and rounded.
pub fn write_png(path: impl AsRef<Path>, frame: &Frame, depth: PngDepth) -> Result<()> {
    write_png_alpha(path, frame, None, depth)
}

/// Write a PNG atomically, RGBA when `alpha` (one value per pixel, [0, 1]) is given.
pub fn write_png_alpha(path: impl AsRef<Path>, frame: &Frame, alpha: Option<&[f32]>, depth: PngDepth) -> Result<()> {
    let path = path.as_ref();
    let out = AtomicPath::new(path)?;
    let (w, h) = (frame.width() as u32, frame.height() as u32);
    if let Some(a) = alpha
        && a.len() != frame.width() * frame.height()
    {
        return Err(Error::format(path, format!("alpha has {} values for {w}x{h} pixels", a.len())));
    }
    let q8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let q16 = |v: f32| (v.clamp(0.0, 1.0) * 65535.0).round() as u16;
    let fmt = image::ImageFormat::Png;
    let res = match (depth, alpha) {
        (PngDepth::Eight, None) => image::RgbImage::from_raw(w, h, frame.to_rgb8()).map(|i| i.save_with_format(out.temp(), fmt)),
        (PngDepth::Sixteen, None) => {
            image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(w, h, frame.to_rgb16()).map(|i| i.save_with_format(out.temp(), fmt))
        }
        (PngDepth::Eight, Some(a)) => {
            let rgb = frame.to_rgb8();
            let v: Vec<u8> = rgb.chunks_exact(3).zip(a).flat_map(|(p, &al)| [p[0], p[1], p[2], q8(al)]).collect();
            image::RgbaImage::from_raw(w, h, v).map(|i| i.save_with_format(out.temp(), fmt))
        }
        (PngDepth::Sixteen, Some(a)) => {
            let rgb = frame.to_rgb16();
            let v: Vec<u16> = rgb
                .chunks_exact(3)
                .zip(a)
                .flat_map(|(p, &al)| [p[0], p[1], p[2], q16(al)])
                .collect();
            image::ImageBuffer::<image::Rgba<u16>, _>::from_raw(w, h, v).map(|i| i.save_with_format(out.temp(), fmt))
        }
    };
    match res {
        Some(Ok(())) => out.commit().map(|_| ()),
        Some(Err(e)) => Err(Error::format(path, format!("cannot write PNG: {e}"))),
        None => Err(Error::format(path, "frame buffer has the wrong size")),
    }
}

/// Read the RGB channels of the first layer of an OpenEXR file (A is ignored; a missing channel
/// is an error). NaN or infinite samples are refused with their position.
pub fn read_exr(path: impl AsRef<Path>) -> Result<Frame> {
    use exr::prelude::read_first_rgba_layer_from_file;
    let path = path.as_ref();
    let image = read_first_rgba_layer_from_file(
        path,
        |res, _| Frame::new(res.width(), res.height()),
        |f: &mut Frame, pos, (r, g, b, _a): (f32, f32, f32, f32)| f.set_pixel(pos.x(), pos.y(), [r, g, b]),
    )
    .map_err(|e| Error::format(path, format!("not a readable RGB OpenEXR file: {e}")))?;
    let frame = image.layer_data.channel_data.pixels;
    if let Some((x, y, channel, value)) = frame.first_non_finite() {
        return Err(Error::NonFinite {
            path: path.to_path_buf(),
            x,
            y,
            channel,
            value,
        });
    }
    Ok(frame)
}

/// Write an RGB OpenEXR file atomically, values stored as they are (no clamping).
pub fn write_exr(path: impl AsRef<Path>, frame: &Frame, precision: ExrPrecision) -> Result<()> {
    use exr::prelude::{f16, write_rgb_file};
    let path = path.as_ref();
    let out = AtomicPath::new(path)?;
    let (w, h) = frame.dims();
    let res = match precision {
        ExrPrecision::Float => write_rgb_file(out.temp(), w, h, |x, y| {
            let p = frame.pixel(x, y);
            (p[0], p[1], p[2])
        }),
        ExrPrecision::Half => write_rgb_file(out.temp(), w, h, |x, y| {
            let p = frame.pixel(x, y);
            (f16::from_f32(p[0]), f16::from_f32(p[1]), f16::from_f32(p[2]))
        }),
    };
    res.map_err(|e| Error::format(path, format!("cannot write OpenEXR: {e}")))?;
    out.commit().map(|_| ())
}

/// Every channel of every layer of an OpenEXR file as f32, keyed by its full name (layer name
/// and channel name joined by '.', as Blender's multilayer files spell them:
/// `ViewLayer.Combined.R`). Returns (width, height, channels).
pub fn read_exr_channels(path: impl AsRef<Path>) -> Result<(usize, usize, std::collections::BTreeMap<String, Vec<f32>>)> {
    use exr::prelude::{FlatSamples, ReadChannels, ReadLayers, read};
    let path = path.as_ref();
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .from_file(path)
        .map_err(|e| Error::format(path, format!("not a readable OpenEXR file: {e}")))?;
    let mut out = std::collections::BTreeMap::new();
    let (mut w, mut h) = (0, 0);
    for layer in &img.layer_data {
        w = layer.size.width();
        h = layer.size.height();
        let prefix = layer.attributes.layer_name.as_ref().map(|n| format!("{n}.")).unwrap_or_default();
        for ch in &layer.channel_data.list {
            let v: Vec<f32> = match &ch.sample_data {
                FlatSamples::F32(v) => v.clone(),
                FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
                FlatSamples::U32(v) => v.iter().map(|&x| x as f32).collect(),
            };
            out.insert(format!("{prefix}{}", ch.name), v);
        }
    }
    Ok((w, h, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: usize, h: usize, scale: f32) -> Frame {
        let mut f = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                f.set_pixel(
                    x,
                    y,
                    [
                        x as f32 / w as f32 * scale,
                        y as f32 / h as f32,
                        ((x * 7 + y * 13) % 17) as f32 / 16.0,
                    ],
                );
            }
        }
        f
    }

    fn max_abs(a: &Frame, b: &Frame) -> f32 {
        a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn png8_round_trip_within_half_lsb() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.png");
        let f = gradient(37, 21, 1.0);
        write_png(&p, &f, PngDepth::Eight).unwrap();
        let g = read_image(&p).unwrap();
        assert_eq!(g.dims(), (37, 21));
        assert!(max_abs(&f, &g) <= 0.5 / 255.0 + 1e-7);
        // Re-encoding the decoded frame is exact.
        write_png(&p, &g, PngDepth::Eight).unwrap();
        assert_eq!(read_image(&p).unwrap(), g);
    }

    #[test]
    fn png16_round_trip_within_half_lsb() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.png");
        let f = gradient(33, 17, 1.0);
        write_png(&p, &f, PngDepth::Sixteen).unwrap();
        let g = read_image(&p).unwrap();
        assert!(max_abs(&f, &g) <= 0.5 / 65535.0 + 1e-7);
        assert!(max_abs(&f, &g) > 0.0 || f == g);
    }

    #[test]
    fn exr_float_round_trip_is_exact_and_keeps_hdr() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.exr");
        let f = gradient(19, 11, 25.0); // values up to 25, far above 1
        write_exr(&p, &f, ExrPrecision::Float).unwrap();
        assert_eq!(read_image(&p).unwrap(), f);
        assert_eq!(image_dims(&p).unwrap(), (19, 11));
    }

    #[test]
    fn exr_half_round_trip_within_half_precision() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.exr");
        let f = gradient(19, 11, 25.0);
        write_exr(&p, &f, ExrPrecision::Half).unwrap();
        let g = read_exr(&p).unwrap();
        for (a, b) in f.data().iter().zip(g.data()) {
            assert!((a - b).abs() <= a.abs() * 4.9e-4 + 6.1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn exr_holding_nan_is_refused_with_its_position() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("nan.exr");
        let mut f = gradient(8, 8, 1.0);
        f.set_pixel(5, 3, [0.0, f32::NAN, 0.0]);
        write_exr(&p, &f, ExrPrecision::Float).unwrap();
        let err = read_image(&p).unwrap_err().to_string();
        assert!(
            err.contains("nan.exr") && err.contains("non-finite") && err.contains("x=5, y=3, channel 1"),
            "{err}"
        );
    }

    #[test]
    fn garbage_png_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("bad.png");
        std::fs::write(&p, b"not a png at all").unwrap();
        let err = read_image(&p).unwrap_err().to_string();
        assert!(err.contains("bad.png") && err.contains("cannot decode"), "{err}");
    }

    #[test]
    fn write_leaves_no_temporary_behind() {
        let d = tempfile::tempdir().unwrap();
        write_png(d.path().join("x.png"), &gradient(4, 4, 1.0), PngDepth::Eight).unwrap();
        let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("x.png")]);
    }
}
