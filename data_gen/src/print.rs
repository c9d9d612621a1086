//! Generated print (SPADE-2): text pages, labels, tickets and receipts, set in a font the machine
//! has, as an albedo image for Blender. Everything comes from the [`PrintPlan`] (its seed, font,
//! colours), so a sequence's texture is rebuilt from its meta.json alone. Text is small against
//! the object (a body line is a few pixels tall at 256x256): the detail a highlight hides.

use ab_glyph::{Font, FontVec, PxScale, ScaleFont, point};
use serde::{Deserialize, Serialize};
use spade_core::Frame;
use spade_core::rng::Rng;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PrintKind {
    Page,
    Label,
    Ticket,
    Receipt,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrintPlan {
    pub kind: PrintKind,
    /// The font file (absolute path, from the machine's fonts).
    pub font: String,
    /// A second font for headings.
    pub heading_font: String,
    pub width: usize,
    pub height: usize,
    pub paper: [f64; 3],
    pub ink: [f64; 3],
    pub accent: [f64; 3],
    /// Body text height in texture pixels.
    pub body_px: f64,
    pub seed: u64,
}

const WORDS: &[&str] = &[
    "lorem",
    "ipsum",
    "dolor",
    "sit",
    "amet",
    "consectetur",
    "adipiscing",
    "elit",
    "sed",
    "do",
    "eiusmod",
    "tempor",
    "incididunt",
    "ut",
    "labore",
    "et",
    "dolore",
    "magna",
    "aliqua",
    "enim",
    "ad",
    "minim",
    "veniam",
    "quis",
    "nostrud",
    "exercitation",
    "ullamco",
    "laboris",
    "nisi",
    "aliquip",
    "ex",
    "ea",
    "commodo",
    "consequat",
    "duis",
    "aute",
    "irure",
    "in",
    "reprehenderit",
    "voluptate",
    "velit",
    "esse",
    "cillum",
    "fugiat",
    "nulla",
    "pariatur",
    "excepteur",
    "sint",
    "occaecat",
    "cupidatat",
    "non",
    "proident",
    "sunt",
    "culpa",
    "qui",
    "officia",
    "deserunt",
    "mollit",
    "anim",
    "id",
    "est",
    "laborum",
    "SPADE",
    "Nr.",
    "2026",
    "total",
    "price",
    "net",
    "batch",
    "best",
    "before",
    "ingredients",
];

fn sentence(rng: &mut Rng, words: usize) -> String {
    let mut s = String::new();
    for i in 0..words {
        if i > 0 {
            s.push(' ');
        }
        let w = *rng.pick(WORDS);
        if i == 0 {
            let mut c = w.chars();
            if let Some(f) = c.next() {
                s.extend(f.to_uppercase());
                s.push_str(c.as_str());
            }
        } else {
            s.push_str(w);
        }
    }
    s
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<[f32; 3]>,
}

impl Canvas {
    fn blend(&mut self, x: i64, y: i64, c: [f64; 3], a: f32) {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return;
        }
        let p = &mut self.px[y as usize * self.w + x as usize];
        for i in 0..3 {
            p[i] = p[i] * (1.0 - a) + c[i] as f32 * a;
        }
    }
    fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [f64; 3]) {
        for y in y0.max(0.0) as i64..y1.min(self.h as f64) as i64 {
            for x in x0.max(0.0) as i64..x1.min(self.w as f64) as i64 {
                self.blend(x, y, c, 1.0);
            }
        }
    }
    /// Text from `at` = (x, baseline y); returns the advance. Stops at `max_x`.
    fn text(&mut self, font: &FontVec, size: f64, at: (f64, f64), max_x: f64, s: &str, c: [f64; 3]) -> f64 {
        let (x, y) = at;
        let sf = font.as_scaled(PxScale::from(size as f32));
        let mut pen = x as f32;
        let mut prev = None;
        for ch in s.chars() {
            let id = font.glyph_id(ch);
            if let Some(p) = prev {
                pen += sf.kern(p, id);
            }
            let adv = sf.h_advance(id);
            if pen + adv > max_x as f32 {
                break;
            }
            let g = id.with_scale_and_position(PxScale::from(size as f32), point(pen, y as f32));
            if let Some(o) = font.outline_glyph(g) {
                let b = o.px_bounds();
                o.draw(|gx, gy, cov| self.blend(b.min.x as i64 + gx as i64, b.min.y as i64 + gy as i64, c, cov));
            }
            pen += adv;
            prev = Some(id);
        }
        pen as f64 - x
    }
}

/// Why a print could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PrintError {
    #[error("{path}: {source}")]
    FontRead { path: String, source: std::io::Error },
    #[error("{path}: not a font the rasteriser reads ({source})")]
    Font { path: String, source: ab_glyph::InvalidFont },
    #[error(transparent)]
    Image(#[from] spade_core::Error),
}

/// Render the print to a frame (display values).
pub fn render(plan: &PrintPlan) -> Result<Frame, PrintError> {
    let load = |p: &str| -> Result<FontVec, PrintError> {
        let bytes = std::fs::read(p).map_err(|source| PrintError::FontRead {
            path: p.to_string(),
            source,
        })?;
        FontVec::try_from_vec(bytes).map_err(|source| PrintError::Font {
            path: p.to_string(),
            source,
        })
    };
    let body = load(&plan.font)?;
    let head = load(&plan.heading_font)?;
    let (w, h) = (plan.width, plan.height);
    let mut cv = Canvas {
        w,
        h,
        px: vec![plan.paper.map(|v| v as f32); w * h],
    };
    let mut rng = Rng::new(plan.seed);
    let (wf, hf) = (w as f64, h as f64);
    let bp = plan.body_px;
    let margin = wf * rng.range(0.04, 0.09);
    match plan.kind {
        PrintKind::Page => {
            let mut y = margin + bp * 3.0;
            cv.text(&head, bp * 2.6, (margin, y), wf - margin, &sentence(&mut rng, 3), plan.ink);
            y += bp * 1.6;
            cv.rect(margin, y, wf - margin, y + bp * 0.18, plan.accent);
            y += bp * 1.8;
            let columns = 1 + rng.below(2);
            let col_w = (wf - 2.0 * margin - (columns - 1) as f64 * bp * 1.5) / columns as f64;
            let top = y;
            for col in 0..columns {
                let x0 = margin + col as f64 * (col_w + bp * 1.5);
                y = top;
                // A picture block in one column, sometimes.
                if col == 0 && rng.f64() < 0.5 {
                    let ph = col_w * rng.range(0.4, 0.7);
                    cv.rect(x0, y, x0 + col_w, y + ph, plan.accent);
                    y += ph + bp;
                }
                while y < hf - margin {
                    cv.text(&body, bp, (x0, y), x0 + col_w, &sentence(&mut rng, 12), plan.ink);
                    y += bp * 1.35;
                    if rng.f64() < 0.12 {
                        y += bp * 0.9; // paragraph
                    }
                }
            }
        }
        PrintKind::Label => {
            // A coloured band with a brand name, small print around it, a barcode.
            let band0 = hf * rng.range(0.25, 0.4);
            let band1 = band0 + hf * rng.range(0.2, 0.3);
            cv.rect(0.0, band0, wf, band1, plan.accent);
            let brand = sentence(&mut rng, 1).to_uppercase();
            cv.text(
                &head,
                (band1 - band0) * 0.6,
                (margin, band1 - (band1 - band0) * 0.25),
                wf - margin,
                &brand,
                plan.paper,
            );
            let mut y = margin + bp;
            while y < band0 - bp * 0.5 {
                cv.text(&body, bp, (margin, y), wf - margin, &sentence(&mut rng, 14), plan.ink);
                y += bp * 1.3;
            }
            y = band1 + bp * 1.5;
            let bar_x = wf * rng.range(0.55, 0.7);
            while y < hf - margin {
                cv.text(&body, bp, (margin, y), bar_x - bp, &sentence(&mut rng, 10), plan.ink);
                y += bp * 1.3;
            }
            let (bx0, by0, by1) = (bar_x, band1 + bp * 2.0, (band1 + hf * 0.3).min(hf - margin));
            let mut x = bx0;
            while x < wf - margin {
                let bw = bp * rng.range(0.1, 0.45);
                if rng.f64() < 0.55 {
                    cv.rect(x, by0, x + bw, by1, plan.ink);
                }
                x += bw;
            }
        }
        PrintKind::Ticket => {
            // Boxes with numbers, a perforation line, a big title.
            cv.rect(0.0, 0.0, wf, hf * 0.18, plan.accent);
            cv.text(
                &head,
                hf * 0.1,
                (margin, hf * 0.13),
                wf - margin,
                &sentence(&mut rng, 2).to_uppercase(),
                plan.paper,
            );
            let rows = 3 + rng.below(3);
            let cols = 2 + rng.below(3);
            let (gx0, gy0, gx1, gy1) = (margin, hf * 0.24, wf * 0.72, hf - margin);
            for r in 0..rows {
                for c in 0..cols {
                    let x0 = gx0 + (gx1 - gx0) * c as f64 / cols as f64;
                    let y0 = gy0 + (gy1 - gy0) * r as f64 / rows as f64;
                    let (x1, y1) = (x0 + (gx1 - gx0) / cols as f64, y0 + (gy1 - gy0) / rows as f64);
                    let t = bp * 0.15;
                    for (a, b, cc, d) in [
                        (x0, y0, x1, y0 + t),
                        (x0, y1 - t, x1, y1),
                        (x0, y0, x0 + t, y1),
                        (x1 - t, y0, x1, y1),
                    ] {
                        cv.rect(a, b, cc, d, plan.ink);
                    }
                    cv.text(
                        &body,
                        bp * 0.8,
                        (x0 + bp * 0.4, y0 + bp * 1.2),
                        x1 - bp * 0.3,
                        &sentence(&mut rng, 2),
                        plan.ink,
                    );
                    let num = format!("{}", rng.below(100000));
                    cv.text(&head, bp * 1.8, (x0 + bp * 0.4, y1 - bp * 0.6), x1 - bp * 0.3, &num, plan.ink);
                }
            }
            let px = wf * 0.78;
            let mut y = hf * 0.2;
            while y < hf {
                cv.rect(px, y, px + bp * 0.2, y + bp * 0.5, plan.ink);
                y += bp;
            }
            let mut y = hf * 0.3;
            while y < hf - margin {
                cv.text(&body, bp * 0.9, (px + bp, y), wf - bp * 0.5, &sentence(&mut rng, 3), plan.ink);
                y += bp * 1.4;
            }
        }
        PrintKind::Receipt => {
            let mut y = margin + bp * 2.0;
            cv.text(
                &head,
                bp * 2.0,
                (margin, y),
                wf - margin,
                &sentence(&mut rng, 2).to_uppercase(),
                plan.ink,
            );
            y += bp * 2.0;
            while y < hf - margin {
                let n = 1 + rng.below(3);
                let item = sentence(&mut rng, n);
                cv.text(&body, bp, (margin, y), wf * 0.7, &item, plan.ink);
                let price = format!("{}.{:02}", rng.below(200), rng.below(100));
                cv.text(&body, bp, (wf * 0.75, y), wf - margin, &price, plan.ink);
                y += bp * 1.25;
                if rng.f64() < 0.1 {
                    let mut x = margin;
                    while x < wf - margin {
                        cv.rect(x, y - bp * 0.4, x + bp * 0.5, y - bp * 0.3, plan.ink);
                        x += bp;
                    }
                    y += bp * 0.6;
                }
            }
        }
    }
    let data: Vec<f32> = cv.px.iter().flat_map(|p| p.iter().map(|v| v.clamp(0.0, 1.0))).collect();
    Ok(Frame::from_vec(w, h, data)?)
}

/// Render and write the print as an 8-bit PNG.
pub fn write(plan: &PrintPlan, path: &Path) -> Result<(), PrintError> {
    let f = render(plan)?;
    Ok(spade_core::image_io::write_png(path, &f, spade_core::image_io::PngDepth::Eight)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn font() -> Option<String> {
        [
            "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
            "/usr/share/fonts/truetype/dejavu/DejaVuSerif.ttf",
        ]
        .iter()
        .find(|p| Path::new(p).exists())
        .map(|s| s.to_string())
    }

    #[test]
    fn every_kind_prints_ink_on_paper_deterministically() {
        let Some(f) = font() else {
            eprintln!("skipped: no DejaVu font (scripts/bootstrap.sh full installs it)");
            return;
        };
        for kind in [PrintKind::Page, PrintKind::Label, PrintKind::Ticket, PrintKind::Receipt] {
            let p = PrintPlan {
                kind,
                font: f.clone(),
                heading_font: f.clone(),
                width: 256,
                height: 256,
                paper: [0.95, 0.94, 0.9],
                ink: [0.05, 0.05, 0.1],
                accent: [0.7, 0.1, 0.1],
                body_px: 9.0,
                seed: 5,
            };
            let img = render(&p).unwrap();
            assert_eq!(img, render(&p).unwrap(), "{kind:?} is deterministic");
            let dark = img.data().chunks(3).filter(|c| c[0] < 0.3 && c[1] < 0.3).count();
            let paper = img.data().chunks(3).filter(|c| c[0] > 0.9).count();
            assert!(dark > 256 * 256 / 100, "{kind:?}: some ink ({dark} px)");
            assert!(paper > 256 * 256 / 5, "{kind:?}: mostly paper ({paper} px)");
            // Fine detail: many ink/paper transitions along rows.
            let edges: usize = (0..256)
                .map(|y| {
                    (1..256)
                        .filter(|&x| (img.pixel(x, y)[1] - img.pixel(x - 1, y)[1]).abs() > 0.3)
                        .count()
                })
                .sum();
            assert!(edges > 500, "{kind:?}: {edges} edges");
        }
        let bad = PrintPlan {
            kind: PrintKind::Page,
            font: "/nonexistent.ttf".into(),
            heading_font: f.clone(),
            width: 8,
            height: 8,
            paper: [1.0; 3],
            ink: [0.0; 3],
            accent: [0.0; 3],
            body_px: 4.0,
            seed: 0,
        };
        assert!(render(&bad).unwrap_err().to_string().contains("/nonexistent.ttf"));
    }
}
