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

/// A frame read from the source, checked: decoded, finite, and the size of the earlier ones.
fn checked(f: spade_core::Result<Frame>, index: u64, earlier: Option<(usize, usize)>) -> Result<Frame, RunError> {
    let f = f.map_err(|e| RunError::Io(e.to_string()))?;
    check_input(index, &f)?;
    match earlier {
        Some((w, h)) if (w, h) != f.dims() => Err(RunError::Io(format!(
            "frame {index} is {}x{}, earlier frames are {w}x{h}",
            f.width(),
            f.height()
        ))),
        _ => Ok(f),
    }
}

/// One call of the method on a window: its outputs, checked to be one a frame, and its highlight
/// maps (none where it gives none); the call's time goes into `s.method_ms`.
fn call(method: &mut dyn Method, buf: &[Frame], s: &mut Summary) -> Result<(Vec<Frame>, Vec<Option<Frame>>), RunError> {
    let t0 = Instant::now();
    let outs = method.process(buf)?;
    s.method_ms += t0.elapsed().as_secs_f64() * 1e3;
    if outs.len() < buf.len() {
        return Err(RunError::Method(MethodError::Model(format!(
            "the method gave {} outputs for {} frames",
            outs.len(),
            buf.len()
        ))));
    }
    let hls = match method.take_highlight() {
        Some(h) => h.into_iter().map(Some).collect(),
        None => Vec::new(),
    };
    Ok((outs, hls))
}

pub fn run(
    source: &mut dyn Iterator<Item = spade_core::Result<Frame>>,
    method: &mut dyn Method,
    opts: &RunOptions,
    interrupted: &AtomicBool,
    emit: &mut dyn FnMut(Emitted) -> Result<(), RunError>,
) -> Result<Summary, RunError> {
    let temporal = method.is_temporal();
    if temporal && method.context() > 0 {
        return run_context(source, method, opts, interrupted, emit);
    }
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
                    let f = checked(f, next_index, buf.first().map(Frame::dims))?;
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
        let (outs, mut hls) = if skip {
            s.skipped += fresh as u64;
            (buf.clone(), Vec::new())
        } else {
            call(method, &buf, &mut s)?
        };
        let keep_from = if eof { buf.len() } else { buf.len() - o };
        let mut next_pending = Vec::new();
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

/// The context radius a window of `window` frames can give: at least one frame of each window
/// is output with `c` neighbours each side, so `window >= 2c + 1`.
pub fn context_for(window: usize, wanted: usize) -> usize {
    wanted.min(window.saturating_sub(1) / 2)
}

/// Windows for a method with context `c` (`Method::context`): each call outputs up to
/// `window - 2c` frames (at least one), each with its `c` neighbours each side in the call (at
/// the video's ends, as many as there are), and the next call carries those neighbours over, so
/// the output is what the method gives on the whole sequence at once. Each frame's output is
/// taken whole (no cross-fade; `opts.overlap` is not used). Where the method keeps what it made of
/// the frames it was handed (`Method::holds_carried`: the working-resolution wrapper keeps their
/// reduced copies), the frames already output are kept only as empty placeholders, so the
/// full-resolution frames held are those not yet output: at most `window - c`.
fn run_context(
    source: &mut dyn Iterator<Item = spade_core::Result<Frame>>,
    method: &mut dyn Method,
    opts: &RunOptions,
    interrupted: &AtomicBool,
    emit: &mut dyn FnMut(Emitted) -> Result<(), RunError>,
) -> Result<Summary, RunError> {
    let w = opts.window.max(1);
    let c = context_for(w, method.context());
    let per_call = (w - 2 * c).max(1);
    let mut source = source.peekable();
    let mut s = Summary::default();
    // The window: frames `first..first + buf.len()` of the video; those before `emitted` are out.
    let mut buf: Vec<Frame> = Vec::with_capacity(w);
    let mut first = 0usize;
    let mut emitted = 0usize;
    let mut dims: Option<(usize, usize)> = None;
    // Frames of `buf` the last call of the method had too (0 after a window left out).
    let mut shared = 0usize;
    loop {
        if interrupted.load(Ordering::Relaxed) {
            return Err(RunError::Interrupted);
        }
        // Enough frames to output `per_call` with their context after them.
        while first + buf.len() < emitted + per_call + c {
            match source.next() {
                Some(f) => {
                    let f = checked(f, (first + buf.len()) as u64, dims)?;
                    dims = Some(f.dims());
                    buf.push(f);
                }
                None => break,
            }
        }
        // The last window is known before it runs, so its last frames come from it.
        let eof = source.peek().is_none();
        let held = buf.iter().filter(|f| f.width() > 0).count();
        s.max_frames_held = s.max_frames_held.max(held);
        if first + buf.len() == emitted {
            break; // nothing left to output (or an empty video)
        }
        s.windows += 1;
        let from = emitted - first;
        let to = if eof { buf.len() } else { buf.len() - c };
        // A window is left out only whole and with every frame's pixels at hand.
        let skip = held == buf.len() && opts.skip_clean.is_some_and(|t| buf.iter().all(|f| is_clean(f, t)));
        if skip {
            s.skipped += (to - from) as u64;
            for (i, f) in buf.iter().enumerate().take(to).skip(from) {
                emit(Emitted {
                    index: (first + i) as u64,
                    input: f,
                    output: f.clone(),
                    highlight: None,
                })?;
            }
            shared = 0;
        } else {
            // At the video's end a window can have more to output than one call gives: the same
            // frames again, the next part (what the method made of them is kept).
            let mut a = from;
            while a < to {
                let b = (a + per_call).min(to);
                method.carried(shared);
                method.set_emit(a..b);
                let (outs, mut hls) = call(method, &buf, &mut s)?;
                for (i, out) in outs.into_iter().enumerate().take(b).skip(a) {
                    let hl = hls.get_mut(i).and_then(Option::take);
                    emit(Emitted {
                        index: (first + i) as u64,
                        input: &buf[i],
                        output: out,
                        highlight: hl.as_ref(),
                    })?;
                }
                shared = buf.len();
                a = b;
            }
        }
        emitted = first + to;
        s.frames = emitted as u64;
        if eof {
            break;
        }
        // Frames no later output needs as a neighbour leave; those output stay as neighbours,
        // as placeholders where the method keeps what it made of them.
        let drop = (emitted - first).saturating_sub(c);
        buf.drain(..drop);
        first += drop;
        shared = shared.saturating_sub(drop);
        if shared > 0 && method.holds_carried() {
            for f in &mut buf[..emitted - first] {
                *f = Frame::new(0, 0);
            }
        }
    }
    s.frames = emitted as u64;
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

    /// A method with context `c`: frame t's output is the sum of the values of the frames within
    /// `c` of it in the call (as the aligned model fuses the neighbours it is given), plus 1000
    /// for every one missing (cut off by the call's ends), so a frame output from a call where
    /// it is not centred shows as a value the whole sequence does not give. Frames outside
    /// `set_emit` come back as a placeholder. With `holds` it keeps the values of its last call's
    /// frames and reads carried frames from them (they may come as placeholders); it records
    /// the frames new to each call and how many outputs each call was asked for.
    struct ContextSum {
        c: usize,
        holds: bool,
        emit: Option<std::ops::Range<usize>>,
        carry: usize,
        last: Vec<f32>,
        carried: Vec<usize>,
        fresh: Vec<f32>,
        asked: Vec<usize>,
    }
    impl ContextSum {
        fn new(c: usize, holds: bool) -> ContextSum {
            ContextSum {
                c,
                holds,
                emit: None,
                carry: 0,
                last: Vec::new(),
                carried: Vec::new(),
                fresh: Vec::new(),
                asked: Vec::new(),
            }
        }
    }
    impl Method for ContextSum {
        fn kind(&self) -> crate::methods::MethodKind {
            crate::methods::MethodKind::Aligned
        }
        fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
            let n = frames.len();
            let emit = self.emit.take().unwrap_or(0..n);
            self.asked.push(emit.len());
            let k = std::mem::take(&mut self.carry);
            assert!(k <= self.last.len() && k <= n);
            let mut vals: Vec<f32> = self.last[self.last.len() - k..].to_vec();
            for f in &frames[k..] {
                assert!(f.width() > 0, "a placeholder outside the carried frames");
                vals.push(f.pixel(0, 0)[0]);
                self.fresh.push(f.pixel(0, 0)[0]);
            }
            if !self.holds {
                assert!(frames.iter().all(|f| f.width() > 0), "placeholders for a method that does not hold");
            }
            self.last = vals.clone();
            Ok((0..n)
                .map(|t| {
                    if !emit.contains(&t) {
                        return Frame::new(0, 0);
                    }
                    let lo = t.saturating_sub(self.c);
                    let hi = (t + self.c).min(n - 1);
                    let sum: f32 = vals[lo..=hi].iter().sum();
                    let missing = (2 * self.c + 1) - (hi - lo + 1);
                    Frame::filled(1, 1, [sum + 1000.0 * missing as f32, 0.0, 0.0])
                })
                .collect())
        }
        fn is_temporal(&self) -> bool {
            true
        }
        fn context(&self) -> usize {
            self.c
        }
        fn set_emit(&mut self, range: std::ops::Range<usize>) {
            self.emit = Some(range);
        }
        fn carried(&mut self, n: usize) {
            self.carry = n;
            self.carried.push(n);
        }
        fn holds_carried(&self) -> bool {
            self.holds
        }
    }

    #[test]
    fn a_method_with_context_gives_in_windows_what_it_gives_on_the_whole_sequence() {
        for holds in [false, true] {
            for (n, w, c) in [
                (1, 16, 8),
                (5, 17, 8),
                (17, 17, 8),
                (18, 17, 8),
                (40, 17, 8),
                (40, 32, 8),
                (33, 32, 8),
                (9, 5, 2),
                (30, 6, 2),
                (12, 4, 8),
            ] {
                let all: Vec<Frame> = frames(n).into_iter().map(|f| f.unwrap()).collect();
                let whole = ContextSum::new(c, false).process(&all).unwrap();
                let mut m = ContextSum::new(c, holds);
                let (s, got) = run_on(n, &mut m, w, 0);
                let case = format!("n {n} window {w} context {c} holds {holds}");
                assert_eq!(s.frames as usize, n, "{case}");
                assert_eq!(got.len(), n, "{case}");
                for (k, (i, out, inp)) in got.iter().enumerate() {
                    assert_eq!(*i as usize, k, "{case}: in order, once each");
                    assert!((inp - k as f32 / 100.0).abs() < 1e-6);
                    // A window shorter than 2c + 1 cannot give every frame its context.
                    assert!(
                        w < 2 * c + 1 || (out - whole[k].pixel(0, 0)[0]).abs() < 1e-4,
                        "{case}: frame {k} gave {out}, the whole sequence {}",
                        whole[k].pixel(0, 0)[0]
                    );
                }
                let cc = context_for(w, c);
                let per_call = (w - 2 * cc).max(1);
                // Each frame is new to exactly one call (nothing made twice), each call outputs at
                // most `per_call` frames, and the first call shares nothing.
                let want: Vec<f32> = (0..n).map(|k| k as f32 / 100.0).collect();
                assert_eq!(m.fresh, want, "{case}");
                assert!(m.asked.iter().all(|&a| a >= 1 && a <= per_call), "{case}: {:?}", m.asked);
                assert_eq!(m.carried.first(), Some(&0), "{case}");
                // The full frames held: the window, or (holds) those not yet output.
                let cap = if holds { per_call + cc } else { w };
                assert!(s.max_frames_held <= cap.max(1), "{case}: held {}", s.max_frames_held);
            }
        }
    }

    #[test]
    fn a_frame_of_another_size_is_refused_by_index_with_or_without_context() {
        for context in [0, 2] {
            let mut src = vec![
                Ok(Frame::filled(4, 2, [0.1, 0.2, 0.3])),
                Ok(Frame::filled(4, 2, [0.1, 0.2, 0.3])),
                Ok(Frame::filled(5, 2, [0.1, 0.2, 0.3])),
            ]
            .into_iter();
            let mut m = ContextSum::new(context, false);
            let mut marker = WindowMarker;
            let method: &mut dyn Method = if context > 0 { &mut m } else { &mut marker };
            let err = run(&mut src, method, &RunOptions::default(), &AtomicBool::new(false), &mut |_| Ok(())).unwrap_err();
            assert_eq!(err.to_string(), "frame 2 is 5x2, earlier frames are 4x2", "context {context}");
        }
    }

    /// `m` run on `frames(n)` in windows of `w` overlapping by `o`: the summary and, per output
    /// frame, its index, the output's and the input's first value.
    fn run_on(n: usize, m: &mut dyn Method, w: usize, o: usize) -> (Summary, Vec<(u64, f32, f32)>) {
        let mut src = frames(n).into_iter();
        let mut got = Vec::new();
        let s = run(
            &mut src,
            m,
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
        (s, got)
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
            let (s, got) = run_on(n, &mut WindowMarker, w, o);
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
