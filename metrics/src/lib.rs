//! spade-metrics: PSNR, SSIM, temporal consistency, warping error and highlight error on
//! spade-core frames (issue 4).
