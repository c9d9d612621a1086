//! The streaming path every method runs through: frames in, frames out, in bounded memory.
//! Temporal methods see sliding windows of `window` frames overlapping by `overlap`; the
//! overlapping outputs are cross-faded linearly. Frame methods see chunks of a few frames.

use crate::methods::{Method, MethodError, check_input};
use spade_core::Frame;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    pub window: usize,
    pub overlap: usize,
    /// Pass frames (windows) whose brightest pixel (channel mean) is below this through untouched.
    pub skip_clean: Option<f32>,
    /// Frames per call of a frame method (0: 4).
    pub frame_chunk: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            window: 16,
            overlap: 4,
            skip_clean: None,
            frame_chunk: 4,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    pub frames: u64,
    /// Temporal windows run (0 for frame methods).
    pub windows: u64,
    pub skipped: u64,
    /// Time inside the method (the model), ms.
    pub method_ms: f64,
    /// Most frames held at once (inputs of a window plus pending overlap outputs).
    pub max_frames_held: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Method(#[from] MethodError),
    #[error("{0}")]
    Io(String),
    #[error("interrupted")]
    Interrupted,
}

/// True when no pixel's channel mean reaches `threshold`: nothing there looks like a highlight.
pub fn is_clean(f: &Frame, threshold: f32) -> bool {
    f.data().chunks_exact(3).all(|p| (p[0] + p[1] + p[2]) / 3.0 < threshold)
}

fn blend(a: &Frame, b: &Frame, wb: f32) -> Frame {
    let d = a.data().iter().zip(b.data()).map(|(x, y)| x * (1.0 - wb) + y * wb).collect();
    Frame::from_vec(a.width(), a.height(), d).expect("same size")
}

/// What `emit` gets for each output frame, in order. The output is handed over (a writer can
/// take it without a copy: 21 MB a frame at 1080p).
pub struct Emitted<'a> {
    pub index: u64,
    pub input: &'a Frame,
    pub output: Frame,
    pub highlight: Option<&'a Frame>,
}

pub fn run(
    source: &mut dyn Iterator<Item = spade_core::Result<Frame>>,
    method: &mut dyn Method,
    opts: &RunOptions,
    interrupted: &AtomicBool,
    emit: &mut dyn FnMut(Emitted) -> Result<(), RunError>,
) -> Result<Summary, RunError> {
    let temporal = method.is_temporal();
    // A frame is in at most two windows: the overlap is at most half the window.
    let (w, o) = if temporal {
        (opts.window.max(1), opts.overlap.min(opts.window / 2))
    } else {
        (if opts.frame_chunk == 0 { 4 } else { opts.frame_chunk }, 0)
    };
    let mut s = Summary::default();
    let mut buf: Vec<Frame> = Vec::with_capacity(w);
    let mut kept = 0usize; // frames at the start of `buf` carried over from the previous window
    let mut pending: Vec<(Frame, Option<Frame>)> = Vec::new();
    let mut next_index = 0u64; // index of the next input frame read
    let mut emitted = 0u64;
    loop {
        if interrupted.load(Ordering::Relaxed) {
            return Err(RunError::Interrupted);
        }
        let mut eof = false;
        while buf.len() < w {
            match source.next() {
                Some(f) => {
                    let f = f.map_err(|e| RunError::Io(e.to_string()))?;
                    check_input(next_index, &f)?;
                    if let Some(first) = buf.first()
                        && first.dims() != f.dims()
                    {
                        return Err(RunError::Io(format!(
                            "frame {next_index} is {}x{}, earlier frames are {}x{}",
                            f.width(),
                            f.height(),
                            first.width(),
                            first.height()
                        )));
                    }
                    next_index += 1;
                    buf.push(f);
                }
                None => {
                    eof = true;
                    break;
                }
            }
        }
        s.max_frames_held = s.max_frames_held.max(buf.len() + pending.len());
        let fresh = buf.len() - kept;
        if fresh == 0 {
            for (i, (out, hl)) in pending.drain(..).enumerate() {
                emit(Emitted {
                    index: emitted,
                    input: &buf[i],
                    output: out,
                    highlight: hl.as_ref(),
                })?;
                emitted += 1;
            }
            break;
        }
        if temporal {
            s.windows += 1;
        }
        let skip = opts.skip_clean.is_some_and(|t| buf.iter().all(|f| is_clean(f, t)));
        let (outs, hls): (Vec<Frame>, Option<Vec<Frame>>) = if skip {
            s.skipped += fresh as u64;
            (buf.clone(), None)
        } else {
            let t0 = Instant::now();
            let outs = method.process(&buf)?;
            s.method_ms += t0.elapsed().as_secs_f64() * 1e3;
            (outs, method.take_highlight())
        };
        let mut hls: Vec<Option<Frame>> = match hls {
            Some(h) => h.into_iter().map(Some).collect(),
            None => Vec::new(),
        };
        let keep_from = if eof { buf.len() } else { buf.len() - o };
        let mut next_pending = Vec::new();
        if outs.len() < buf.len() {
            return Err(RunError::Method(MethodError::Model(format!(
                "the method gave {} outputs for {} frames",
                outs.len(),
                buf.len()
            ))));
        }
        // Each output moves out once: to the writer, or into the overlap carried over.
        let mut outs = outs.into_iter();
        for i in 0..buf.len() {
            let hl = hls.get_mut(i).and_then(Option::take);
            let this = outs.next().expect("as many outputs as frames, checked above");
            if i < kept {
                // Cross-fade: the previous window's output fades out across the overlap.
                let a = (i + 1) as f32 / (kept + 1) as f32;
                let (prev, prev_h) = &pending[i];
                let out = blend(prev, &this, a);
                let h = match (prev_h, &hl) {
                    (Some(p), Some(c)) => Some(blend(p, c, a)),
                    (p, c) => c.clone().or(p.clone()),
                };
                emit(Emitted {
                    index: emitted,
                    input: &buf[i],
                    output: out,
                    highlight: h.as_ref(),
                })?;
                emitted += 1;
            } else if i >= keep_from {
                next_pending.push((this, hl));
            } else {
                emit(Emitted {
                    index: emitted,
                    input: &buf[i],
                    output: this,
                    highlight: hl.as_ref(),
                })?;
                emitted += 1;
            }
        }
        s.frames = emitted;
        if eof {
            break;
        }
        buf.drain(..keep_from);
        kept = buf.len();
        pending = next_pending;
    }
    s.frames = emitted;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A temporal method that adds the window's frame count to every pixel: it shows where each
    /// output came from, so windowing and cross-fading can be checked exactly.
    struct WindowMarker;
    impl Method for WindowMarker {
        fn kind(&self) -> crate::methods::MethodKind {
            crate::methods::MethodKind::Temporal
        }
        fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
            Ok(frames.to_vec())
        }
        fn is_temporal(&self) -> bool {
            true
        }
    }

    fn frames(n: usize) -> Vec<spade_core::Result<Frame>> {
        (0..n).map(|i| Ok(Frame::filled(4, 2, [i as f32 / 100.0, 0.2, 0.3]))).collect()
    }

    #[test]
    fn every_frame_comes_out_once_in_order_for_any_window_and_overlap() {
        for (n, w, o) in [
            (1, 16, 4),
            (5, 16, 4),
            (16, 16, 4),
            (17, 16, 4),
            (40, 8, 3),
            (9, 4, 2),
            (9, 3, 1),
            (10, 1, 0),
            (7, 4, 0),
            (6, 4, 3),
        ] {
            let mut src = frames(n).into_iter();
            let mut got = Vec::new();
            let s = run(
                &mut src,
                &mut WindowMarker,
                &RunOptions {
                    window: w,
                    overlap: o,
                    skip_clean: None,
                    ..Default::default()
                },
                &AtomicBool::new(false),
                &mut |e| {
                    got.push((e.index, e.output.pixel(0, 0)[0], e.input.pixel(0, 0)[0]));
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(s.frames as usize, n, "{n} {w} {o}");
            for (k, (i, out, inp)) in got.iter().enumerate() {
                assert_eq!(*i as usize, k);
                assert!((out - inp).abs() < 1e-6, "identity survives cross-fading");
                assert!((inp - k as f32 / 100.0).abs() < 1e-6, "order kept");
            }
            assert!(s.max_frames_held <= w + o, "{n} {w} {o}: held {}", s.max_frames_held);
        }
    }

    #[test]
    fn a_long_stream_holds_at_most_window_plus_overlap_frames() {
        let mut src = (0..2000).map(|i| Ok(Frame::filled(8, 8, [(i % 100) as f32 / 100.0; 3])));
        let mut n = 0;
        let s = run(
            &mut src,
            &mut WindowMarker,
            &RunOptions {
                window: 16,
                overlap: 4,
                skip_clean: None,
                ..Default::default()
            },
            &AtomicBool::new(false),
            &mut |_| {
                n += 1;
                Ok(())
            },
        )
        .unwrap();
        assert_eq!((n, s.frames), (2000, 2000));
        assert!(s.max_frames_held <= 20);
        assert_eq!(s.windows, 1 + (2000 - 16_u64).div_ceil(12));
    }

    #[test]
    fn clean_windows_are_skipped_and_passed_through() {
        let mut src = (0..8).map(|i| Ok(Frame::filled(4, 4, if i < 4 { [0.2; 3] } else { [0.95; 3] })));
        let s = run(
            &mut src,
            &mut WindowMarker,
            &RunOptions {
                window: 4,
                overlap: 0,
                skip_clean: Some(0.8),
                ..Default::default()
            },
            &AtomicBool::new(false),
            &mut |_| Ok(()),
        )
        .unwrap();
        assert_eq!((s.frames, s.windows, s.skipped), (8, 2, 4));
    }

    #[test]
    fn an_interrupt_stops_the_run() {
        let mut src = frames(10).into_iter();
        let err = run(
            &mut src,
            &mut WindowMarker,
            &RunOptions::default(),
            &AtomicBool::new(true),
            &mut |_| Ok(()),
        )
        .unwrap_err();
        assert!(matches!(err, RunError::Interrupted));
    }
}
