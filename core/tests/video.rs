//! Video I/O through the ffmpeg program: round trips, rotation, variable frame rate, audio,
//! and the damaged inputs a user will feed it. Clips are made with ffmpeg's lavfi in the test.

use spade_core::Frame;
use spade_core::sequence::{FrameSink, FrameSource, SourceKind};
use spade_core::video::{self, Rational, VideoCodec, VideoReader, VideoWriter, VideoWriterOptions};
use std::path::Path;
use std::process::Command;

fn ffmpeg(args: &[&str]) {
    let out = Command::new(video::ffmpeg().unwrap())
        .args(["-v", "error", "-y", "-nostdin"])
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "ffmpeg {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// A frame with structure in every channel (and per-frame change).
fn pattern(w: usize, h: usize, t: usize) -> Frame {
    let mut f = Frame::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let r = ((x * 5 + t * 7) % 256) as f32 / 255.0;
            let g = ((y * 9 + x * 3 + t) % 256) as f32 / 255.0;
            let b = (((x ^ y) * 11 + t * 13) % 256) as f32 / 255.0;
            f.set_pixel(x, y, [r, g, b]);
        }
    }
    f
}

fn write_clip(path: &Path, frames: &[Frame], opts: &VideoWriterOptions) {
    let (w, h) = frames[0].dims();
    let mut wr = VideoWriter::create(path, w, h, opts).unwrap();
    for f in frames {
        wr.write(f).unwrap();
    }
    wr.finish().unwrap();
}

#[test]
fn lossless_round_trip_is_exact_in_mp4_and_mkv() {
    let d = tempfile::tempdir().unwrap();
    let frames: Vec<Frame> = (0..8).map(|t| pattern(48, 32, t)).collect();
    for name in ["l.mp4", "l.mkv"] {
        let p = d.path().join(name);
        let opts = VideoWriterOptions {
            fps: Rational::new(24, 1),
            codec: VideoCodec::Lossless,
            audio_from: None,
        };
        write_clip(&p, &frames, &opts);
        let back: Vec<Frame> = VideoReader::open(&p).unwrap().map(|f| f.unwrap()).collect();
        assert_eq!(back.len(), frames.len(), "{name}");
        for (a, b) in frames.iter().zip(&back) {
            assert_eq!(a.to_rgb8(), b.to_rgb8(), "{name}: lossless frames differ");
        }
    }
}

#[test]
fn h264_keeps_frame_rate_count_and_odd_sizes_close() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("c.mp4");
    let frames: Vec<Frame> = (0..6).map(|t| Frame::filled(33, 17, [0.2 + 0.1 * t as f32, 0.5, 0.7])).collect();
    let opts = VideoWriterOptions {
        fps: Rational::new(30000, 1001),
        codec: VideoCodec::H264 {
            crf: 18,
            preset: spade_core::video::X264Preset::Medium,
        },
        audio_from: None,
    };
    write_clip(&p, &frames, &opts);
    let info = video::probe(&p).unwrap();
    assert_eq!(info.fps, Rational::new(30000, 1001));
    assert_eq!(info.frames, Some(6));
    // Odd sizes are padded to even for 4:2:0, stated in VideoWriter docs.
    assert_eq!((info.width, info.height), (34, 18));
    let back: Vec<Frame> = VideoReader::open(&p).unwrap().map(|f| f.unwrap()).collect();
    assert_eq!(back.len(), 6);
    // Flat colours survive H.264 + BT.709 conversion within a few code values.
    for (a, b) in frames.iter().zip(&back) {
        let pa = a.pixel(10, 8);
        let pb = b.pixel(10, 8);
        for c in 0..3 {
            assert!((pa[c] - pb[c]).abs() < 3.0 / 255.0, "{pa:?} vs {pb:?}");
        }
    }
}

#[test]
fn audio_is_carried_over_from_the_source() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("src.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=32x32:rate=10",
        "-f",
        "lavfi",
        "-i",
        "sine=frequency=440:sample_rate=8000",
        "-t",
        "1",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-c:a",
        "aac",
        "-shortest",
        src.to_str().unwrap(),
    ]);
    let mut r = FrameSource::open(&src).unwrap();
    assert!(r.info().has_audio);
    assert_eq!(r.info().kind, SourceKind::Video);
    let opts = VideoWriterOptions {
        fps: r.info().fps.unwrap(),
        codec: VideoCodec::H264 {
            crf: 23,
            preset: spade_core::video::X264Preset::Medium,
        },
        audio_from: Some(src.clone()),
    };
    let out = d.path().join("out.mp4");
    let mut sink = FrameSink::create(
        &out,
        32,
        32,
        &opts,
        spade_core::folder::FolderFormat::Png(spade_core::image_io::PngDepth::Eight),
    )
    .unwrap();
    for f in r.by_ref() {
        sink.write(&f.unwrap()).unwrap();
    }
    sink.finish().unwrap();
    let info = video::probe(&out).unwrap();
    assert!(info.has_audio, "audio stream kept");
    assert_eq!(info.fps, Rational::new(10, 1));
}

#[test]
fn rotated_clip_decodes_upright_with_displayed_size() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.mp4");
    let r = d.path().join("rot.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=64x32:rate=30",
        "-frames:v",
        "5",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        a.to_str().unwrap(),
    ]);
    ffmpeg(&[
        "-i",
        a.to_str().unwrap(),
        "-c",
        "copy",
        "-metadata:s:v:0",
        "rotate=90",
        r.to_str().unwrap(),
    ]);
    let info = video::probe(&r).unwrap();
    assert_eq!(info.rotation.rem_euclid(180), 90);
    assert_eq!((info.width, info.height), (32, 64), "displayed size, not stored size");
    let frames: Vec<Frame> = VideoReader::open(&r).unwrap().map(|f| f.unwrap()).collect();
    assert_eq!(frames.len(), 5);
    assert!(frames.iter().all(|f| f.dims() == (32, 64)));
}

#[test]
fn variable_frame_rate_clip_gives_each_frame_once() {
    let d = tempfile::tempdir().unwrap();
    let v = d.path().join("vfr.mp4");
    // 20 frames with a 3-frame pause after every 5th: a constant-rate decode would add 9 duplicates.
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=64x32:rate=30",
        "-frames:v",
        "20",
        "-vf",
        "setpts='(N+floor(N/5)*3)/30/TB'",
        "-fps_mode",
        "passthrough",
        "-c:v",
        "libx264",
        v.to_str().unwrap(),
    ]);
    let info = video::probe(&v).unwrap();
    assert!(info.variable_frame_rate);
    assert_eq!(VideoReader::open(&v).unwrap().collect::<Result<Vec<_>, _>>().unwrap().len(), 20);
}

#[test]
fn truncated_mp4_is_a_clear_error_naming_the_file() {
    let d = tempfile::tempdir().unwrap();
    for (name, faststart) in [("end.mp4", false), ("fast.mp4", true)] {
        let p = d.path().join(name);
        let mut args = vec![
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=64x48:rate=30",
            "-frames:v",
            "60",
            "-vf",
            "noise=alls=60:allf=t",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
        ];
        if faststart {
            args.extend(["-movflags", "+faststart"]);
        }
        args.push(p.to_str().unwrap());
        ffmpeg(&args);
        let bytes = std::fs::read(&p).unwrap();
        let cut = d.path().join(format!("cut_{name}"));
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = match VideoReader::open(&cut) {
            Err(e) => e.to_string(),
            Ok(r) => {
                let results: Vec<_> = r.collect();
                let last = results.last().unwrap();
                assert!(last.is_err(), "{name}: a truncated stream must end in an error");
                let good = results.iter().filter(|r| r.is_ok()).count();
                assert!(good < 60);
                last.as_ref().unwrap_err().to_string()
            }
        };
        assert!(err.contains(&format!("cut_{name}")), "{err}");
        if faststart {
            assert!(err.contains("stream breaks after frame") && err.contains("of 60"), "{err}");
        } else {
            assert!(err.contains("not a video"), "{err}");
        }
    }
}

#[test]
fn not_a_video_and_missing_file_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("notes.mp4");
    std::fs::write(&p, "this is text").unwrap();
    let err = FrameSource::open(&p).err().unwrap().to_string();
    assert!(err.contains("notes.mp4") && err.contains("not a video"), "{err}");
    let err = FrameSource::open(d.path().join("missing.mp4")).err().unwrap().to_string();
    assert!(err.contains("missing.mp4") && err.contains("no such file"), "{err}");
}

#[test]
fn unfinished_video_leaves_nothing_under_the_final_name() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("partial.mp4");
    {
        let mut w = VideoWriter::create(&p, 16, 16, &VideoWriterOptions::default()).unwrap();
        w.write(&Frame::new(16, 16)).unwrap();
        // a wrong-size frame is refused without killing the file
        assert!(w.write(&Frame::new(8, 8)).unwrap_err().to_string().contains("8x8"));
    }
    assert!(!p.exists());
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "temporary removed");
}

#[test]
fn decoding_streams_with_bounded_memory() {
    // A reader holds one frame buffer: pull a few frames from a long clip and stop early.
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("long.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=320x240:rate=30",
        "-frames:v",
        "300",
        "-c:v",
        "libx264",
        "-preset",
        "ultrafast",
        p.to_str().unwrap(),
    ]);
    let mut r = VideoReader::open(&p).unwrap();
    for _ in 0..3 {
        assert_eq!(r.next().unwrap().unwrap().dims(), (320, 240));
    }
    assert_eq!(r.decoded(), 3);
    drop(r); // kills ffmpeg instead of draining 297 frames
}
