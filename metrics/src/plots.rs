//! PNG charts of a report: the thesis's Figures 6.1-6.3 and the error-against-run-time chart.
//! Text is drawn with DejaVu Sans (Debian's fonts-dejavu-core, installed by the bootstrap's full
//! tier; `SPADE_FONT` names another TTF).

use crate::records::{FrameRecord, SequenceRecord};
use crate::report::method_rank;
use crate::score::FrameScore;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const W: u32 = 900;
const H: u32 = 520;
const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn register_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        let path = std::env::var("SPADE_FONT").unwrap_or_else(|_| DEFAULT_FONT.into());
        let bytes =
            std::fs::read(&path).map_err(|e| format!("{path}: {e}; install fonts with `scripts/bootstrap.sh full` or set SPADE_FONT"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| format!("{path}: not a usable TrueType font"))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

fn colour(i: usize) -> RGBColor {
    const C: [RGBColor; 9] = [
        RGBColor(90, 90, 90),
        RGBColor(230, 120, 20),
        RGBColor(30, 110, 200),
        RGBColor(150, 60, 170),
        RGBColor(20, 160, 80),
        RGBColor(200, 40, 40),
        RGBColor(0, 170, 190),
        RGBColor(160, 120, 40),
        RGBColor(230, 80, 170),
    ];
    C[i % C.len()]
}

fn save(buf: &[u8], path: &Path) -> anyhow::Result<()> {
    let frame = spade_core::Frame::from_rgb8(W as usize, H as usize, buf)?;
    spade_core::image_io::write_png(path, &frame, spade_core::image_io::PngDepth::Eight)?;
    Ok(())
}

/// Mean of a per-frame quantity at each frame index, per method.
fn curves(frames: &[(String, FrameRecord)], get: fn(&FrameScore) -> Option<f64>) -> BTreeMap<(usize, String), Vec<(f64, f64)>> {
    let mut acc: BTreeMap<(usize, String), BTreeMap<usize, (f64, usize)>> = BTreeMap::new();
    for (m, f) in frames {
        if let Some(v) = get(&f.score).filter(|v| v.is_finite()) {
            let e = acc
                .entry((method_rank(m).0, m.clone()))
                .or_default()
                .entry(f.score.index)
                .or_insert((0.0, 0));
            e.0 += v;
            e.1 += 1;
        }
    }
    acc.into_iter()
        .map(|(k, v)| (k, v.into_iter().map(|(i, (s, n))| (i as f64, s / n as f64)).collect()))
        .collect()
}

fn line_chart(path: &Path, title: &str, y_label: &str, series: &[(String, Vec<(f64, f64)>)]) -> anyhow::Result<()> {
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE)?;
        let pts = series.iter().flat_map(|s| s.1.iter());
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::MAX, f64::MIN);
        for (x, y) in pts {
            x1 = x1.max(*x);
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
        if y0 > y1 {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.08).max(1e-6);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x1, (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc("frame index")
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, (name, pts)) in series.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
        root.present()?;
    }
    save(&buf, path)
}

/// Write every chart into `dir`; returns the files written.
pub fn write_plots(dir: &Path, seqs: &[SequenceRecord], frames: &[(String, FrameRecord)]) -> anyhow::Result<Vec<PathBuf>> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let named = |c: BTreeMap<(usize, String), Vec<(f64, f64)>>| c.into_iter().map(|((_, m), v)| (m, v)).collect::<Vec<_>>();

    let p = dir.join("per_frame_psnr.png");
    line_chart(
        &p,
        "PSNR per frame (mean over sequences)",
        "PSNR (dB)",
        &named(curves(frames, |f| Some(f.psnr))),
    )?;
    written.push(p);
    let p = dir.join("per_frame_ssim.png");
    line_chart(
        &p,
        "SSIM per frame (mean over sequences)",
        "SSIM",
        &named(curves(frames, |f| Some(f.ssim))),
    )?;
    written.push(p);

    // Frame-to-frame differences, with the target's own change as the reference curve.
    let mut diffs = named(curves(frames, |f| f.diff_prev));
    if let Some((_, target)) = named(curves(frames, |f| f.target_diff_prev)).into_iter().next() {
        diffs.push(("ground truth".into(), target));
    }
    let p = dir.join("frame_differences.png");
    line_chart(
        &p,
        "Frame-to-frame difference mean |P_t - P_t-1|",
        "mean absolute difference",
        &diffs,
    )?;
    written.push(p);

    // Overall vs highlight-region error, per method (highlight error / 3 = per-channel mean).
    let mut methods: Vec<String> = seqs.iter().map(|s| s.method.clone()).collect();
    methods.sort_by_key(|m| method_rank(m));
    methods.dedup();
    let mean_of = |m: &str, get: &dyn Fn(&FrameScore) -> Option<f64>| {
        let v: Vec<f64> = frames.iter().filter(|(mm, _)| mm == m).filter_map(|(_, f)| get(&f.score)).collect();
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let bars: Vec<(String, f64, f64)> = methods
        .iter()
        .map(|m| {
            (
                m.clone(),
                mean_of(m, &|f| Some(f.mae)),
                mean_of(m, &|f| {
                    f.highlight_error.filter(|_| f.highlight_pixels.unwrap_or(0) > 0).map(|h| h / 3.0)
                }),
            )
        })
        .collect();
    let p = dir.join("overall_vs_highlight.png");
    {
        let mut buf = vec![255u8; (W * H * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
            root.fill(&WHITE)?;
            let ymax = bars.iter().map(|b| b.1.max(b.2)).fold(1e-6, f64::max) * 1.15;
            let n = bars.len().max(1) as f64;
            let mut chart = ChartBuilder::on(&root)
                .caption("Overall vs highlight-region error (mean |P - G| per channel)", ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..n, 0.0..ymax)?;
            let names: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(bars.len().max(1) * 2 + 1)
                .x_label_formatter(&|x| {
                    let i = x.floor() as usize;
                    if (x - i as f64 - 0.5).abs() < 0.26 {
                        names.get(i).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .x_desc("method")
                .y_desc("mean absolute error")
                .label_style(("sans-serif", 14))
                .draw()?;
            let (c0, c1) = (RGBColor(30, 110, 200), RGBColor(230, 120, 20));
            chart
                .draw_series(
                    bars.iter()
                        .enumerate()
                        .map(|(i, b)| Rectangle::new([(i as f64 + 0.12, 0.0), (i as f64 + 0.48, b.1)], c0.filled())),
                )?
                .label("all pixels")
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c0.filled()));
            chart
                .draw_series(
                    bars.iter()
                        .enumerate()
                        .map(|(i, b)| Rectangle::new([(i as f64 + 0.52, 0.0), (i as f64 + 0.88, b.2)], c1.filled())),
                )?
                .label("highlight pixels (input gray > 0.8)")
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c1.filled()));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()?;
            root.present()?;
        }
        save(&buf, &p)?;
    }
    written.push(p);

    // Quality against run time: the error-against-run-time chart.
    let pts: Vec<(String, f64, f64)> = methods
        .iter()
        .map(|m| {
            let rs: Vec<&SequenceRecord> = seqs.iter().filter(|s| &s.method == m).collect();
            let ms = rs.iter().map(|s| s.ms_per_frame).sum::<f64>() / rs.len() as f64;
            let ps: Vec<f64> = rs.iter().map(|s| s.psnr).filter(|p| p.is_finite()).collect();
            (m.clone(), ms.max(1e-3), ps.iter().sum::<f64>() / ps.len().max(1) as f64)
        })
        .collect();
    let p = dir.join("quality_vs_time.png");
    {
        let mut buf = vec![255u8; (W * H * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
            root.fill(&WHITE)?;
            let (x0, x1) = pts.iter().fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
            let (y0, y1) = pts.iter().fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.2), a.1.max(p.2)));
            let mut chart = ChartBuilder::on(&root)
                .caption("PSNR against run time (ms per frame, log scale)", ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d((x0 / 3.0..x1 * 3.0).log_scale(), (y0 - 1.0)..(y1 + 1.0))?;
            chart
                .configure_mesh()
                .x_desc("ms per frame (method only; decode and encode excluded)")
                .y_desc("PSNR (dB)")
                .label_style(("sans-serif", 14))
                .draw()?;
            // Methods of nearly equal cost and quality (the temporal windows) sit on top of each
            // other, so the names and values go into a legend rather than beside the points.
            for (i, (name, x, y)) in pts.iter().enumerate() {
                let c = colour(i);
                chart
                    .draw_series(std::iter::once(Circle::new((*x, *y), 6, c.filled())))?
                    .label(if *x < 1.0 {
                        format!("{name}: {x:.2} ms, {y:.2} dB")
                    } else {
                        format!("{name}: {x:.1} ms, {y:.2} dB")
                    })
                    .legend(move |(lx, ly)| Circle::new((lx + 8, ly), 5, c.filled()));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerMiddle)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()?;
            root.present()?;
        }
        save(&buf, &p)?;
    }
    written.push(p);
    Ok(written)
}
