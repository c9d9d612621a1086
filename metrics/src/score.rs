//! Streaming scores of a whole sequence: push frames in order, one in memory at a time (plus the
//! previous one for the temporal metrics).

use crate::temporal::{diff_vs_target, frame_difference, warping_error};
use crate::{MetricError, Result, SsimKind, highlight_error, psnr, ssim};
use serde::{Deserialize, Serialize, Serializer};
use spade_core::Frame;
use spade_core::flow::Flow;

/// JSON has no infinity: an infinite PSNR is written as the string "inf" (never NaN, never null).
pub fn ser_f64_inf<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    if v.is_infinite() {
        s.serialize_str(if *v > 0.0 { "inf" } else { "-inf" })
    } else {
        s.serialize_f64(*v)
    }
}

/// The inverse of [`ser_f64_inf`]: a number, or the strings "inf" / "-inf".
pub fn de_f64_inf<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum V {
        N(f64),
        S(String),
    }
    match V::deserialize(d)? {
        V::N(v) => Ok(v),
        V::S(s) if s == "inf" => Ok(f64::INFINITY),
        V::S(s) if s == "-inf" => Ok(f64::NEG_INFINITY),
        V::S(s) => Err(serde::de::Error::custom(format!("not a number: {s}"))),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameScore {
    /// 0-based frame index.
    pub index: usize,
    #[serde(serialize_with = "ser_f64_inf", deserialize_with = "de_f64_inf")]
    pub psnr: f64,
    pub ssim: f64,
    /// None without an input frame (the highlight mask comes from the input).
    pub highlight_error: Option<f64>,
    pub highlight_pixels: Option<usize>,
    /// Mean |P - G| over all pixels and channels.
    pub mae: f64,
    /// mean |P_t - P_{t-1}| (None for the first frame).
    pub diff_prev: Option<f64>,
    /// mean |G_t - G_{t-1}|: how much the target itself changes.
    pub target_diff_prev: Option<f64>,
    /// mean |(P_t - P_{t-1}) - (G_t - G_{t-1})|.
    pub diff_vs_target: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceScore {
    pub frames: usize,
    /// Mean PSNR over the frames with finite PSNR; `inf` only if every frame is identical.
    #[serde(serialize_with = "ser_f64_inf")]
    pub psnr: f64,
    /// Frames whose prediction equals the target exactly (infinite PSNR), left out of the mean.
    pub psnr_infinite_frames: usize,
    pub ssim: f64,
    /// The thesis's metric, mean |P_t - P_{t-1}| (rewards frozen output). None for one frame.
    pub temporal_consistency: Option<f64>,
    /// mean |(P_t - P_{t-1}) - (G_t - G_{t-1})|. None for one frame.
    pub temporal_consistency_vs_target: Option<f64>,
    /// Lai et al. 2018 with exact flow; None without flow.
    pub warping_error: Option<f64>,
    /// Mean of per-frame highlight error over all frames (the thesis averages frames with no
    /// highlight pixel in as 0); None without input.
    pub highlight_error: Option<f64>,
    /// Mean over frames that have highlight pixels only.
    pub highlight_error_masked_frames: Option<f64>,
    pub ssim_kind: SsimKind,
}

#[derive(Debug, thiserror::Error)]
#[error("frame {index}: {source}")]
pub struct FrameError {
    pub index: usize,
    #[source]
    pub source: MetricError,
}

pub struct SequenceScorer {
    kind: SsimKind,
    prev: Option<(Frame, Frame, Option<Flow>)>,
    frames: Vec<FrameScore>,
    tc: Vec<f64>,
    tcv: Vec<f64>,
    warp: Vec<f64>,
}

impl SequenceScorer {
    pub fn new(kind: SsimKind) -> Self {
        SequenceScorer {
            kind,
            prev: None,
            frames: Vec::new(),
            tc: Vec::new(),
            tcv: Vec::new(),
            warp: Vec::new(),
        }
    }

    /// Score the next frame. `flow` is this frame's flow (backward to t-1, forward to t+1).
    pub fn push(
        &mut self,
        pred: Frame,
        target: Frame,
        input: Option<&Frame>,
        flow: Option<Flow>,
    ) -> std::result::Result<&FrameScore, FrameError> {
        let index = self.frames.len();
        let r: Result<FrameScore> = (|| {
            let p = psnr(&pred, &target)?;
            let s = ssim(&pred, &target, self.kind)?;
            let h = input.map(|i| highlight_error(&pred, &target, i)).transpose()?;
            let mae = frame_difference(&target, &pred)?;
            let (mut dp, mut dg, mut dv) = (None, None, None);
            if let Some((pp, pg, pflow)) = &self.prev {
                let d = frame_difference(pp, &pred)?;
                let v = diff_vs_target(pp, &pred, pg, &target)?;
                dp = Some(d);
                dg = Some(frame_difference(pg, &target)?);
                dv = Some(v);
                self.tc.push(d);
                self.tcv.push(v);
                if let (Some(fp), Some(fc)) = (pflow, &flow)
                    && let Some(w) = warping_error(pp, &pred, fp, fc)?
                {
                    self.warp.push(w.error);
                }
            }
            Ok(FrameScore {
                index,
                psnr: p,
                ssim: s,
                highlight_error: h.map(|h| h.value),
                highlight_pixels: h.map(|h| h.pixels),
                mae,
                diff_prev: dp,
                target_diff_prev: dg,
                diff_vs_target: dv,
            })
        })();
        let score = r.map_err(|source| FrameError { index, source })?;
        self.frames.push(score);
        self.prev = Some((pred, target, flow));
        Ok(self.frames.last().unwrap())
    }

    pub fn frames(&self) -> &[FrameScore] {
        &self.frames
    }

    pub fn finish(&self) -> SequenceScore {
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let finite: Vec<f64> = self.frames.iter().map(|f| f.psnr).filter(|p| p.is_finite()).collect();
        let inf = self.frames.len() - finite.len();
        let psnr = if finite.is_empty() && inf > 0 {
            f64::INFINITY
        } else {
            mean(&finite).unwrap_or(f64::NAN)
        };
        let ssims: Vec<f64> = self.frames.iter().map(|f| f.ssim).collect();
        let hl: Vec<f64> = self.frames.iter().filter_map(|f| f.highlight_error).collect();
        let hl_masked: Vec<f64> = self
            .frames
            .iter()
            .filter(|f| f.highlight_pixels.unwrap_or(0) > 0)
            .filter_map(|f| f.highlight_error)
            .collect();
        SequenceScore {
            frames: self.frames.len(),
            psnr,
            psnr_infinite_frames: inf,
            ssim: mean(&ssims).unwrap_or(f64::NAN),
            temporal_consistency: mean(&self.tc),
            temporal_consistency_vs_target: mean(&self.tcv),
            warping_error: mean(&self.warp),
            highlight_error: (hl.len() == self.frames.len()).then(|| mean(&hl)).flatten(),
            highlight_error_masked_frames: mean(&hl_masked),
            ssim_kind: self.kind,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_psnr_counts_infinite_frames_instead_of_returning_nan() {
        let mut s = SequenceScorer::new(SsimKind::Uniform7);
        let a = Frame::filled(8, 8, [0.5; 3]);
        let b = Frame::filled(8, 8, [0.6; 3]);
        s.push(a.clone(), a.clone(), None, None).unwrap();
        s.push(b.clone(), a.clone(), None, None).unwrap();
        let r = s.finish();
        assert_eq!(r.psnr_infinite_frames, 1);
        assert!((r.psnr - 20.0).abs() < 1e-5);
        let j = serde_json::to_value(s.frames()).unwrap();
        assert_eq!(j[0]["psnr"], "inf");
        let mut all = SequenceScorer::new(SsimKind::Uniform7);
        all.push(a.clone(), a.clone(), None, None).unwrap();
        assert_eq!(all.finish().psnr, f64::INFINITY);
        assert_eq!(all.finish().temporal_consistency, None);
    }

    #[test]
    fn errors_name_the_frame() {
        let mut s = SequenceScorer::new(SsimKind::Uniform7);
        s.push(Frame::new(8, 8), Frame::new(8, 8), None, None).unwrap();
        let e = s.push(Frame::new(8, 8), Frame::new(9, 8), None, None).err().unwrap().to_string();
        assert!(e.starts_with("frame 1:") && e.contains("9x8"), "{e}");
    }
}
