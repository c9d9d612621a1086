//! spade-infer: remove specular highlights from a video, a folder of frames or an image. The
//! command is `spade_infer::cli`; this file parses, handles Ctrl-C and prints.

use clap::Parser;
use spade_infer::cli::{Args, Failure, run};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

fn main() -> ExitCode {
    let args = Args::parse();
    spade_infer::runtime::keep_freed_frames();
    let (json, quiet) = (args.json, args.quiet);
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    // Ctrl-C and SIGTERM: stop at the next window or tile; unfinished outputs are removed and the
    // ffmpeg children ended on the way out. A second one stops at once (an engine call or an
    // OpenVINO compile can take minutes and is not interruptible): the ffmpeg children are
    // killed, the unfinished outputs' temporaries removed, and the process exits 130 without
    // waiting for the call.
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            // The ffmpeg decoder and encoder run in their own process group (the terminal's
            // Ctrl-C does not reach them): ended first, so no encoder finishes a removed output.
            spade_core::video::end_children();
            let n = spade_core::atomic::remove_unfinished();
            eprintln!("\nspade-infer: interrupted again: stopped now ({n} unfinished output(s) removed); no output written");
            std::process::exit(130);
        }
        spade_infer::interrupt::request();
        if !quiet {
            eprintln!("\nspade-infer: stopping after the model call under way (interrupt again to stop now)");
        }
    });
    match run(args, &interrupted) {
        Ok(report) => {
            if json {
                println!("{}", report.to_json());
            } else if !quiet {
                eprintln!("{}", report.to_text());
            }
            ExitCode::SUCCESS
        }
        Err(Failure::Interrupted) => {
            eprintln!("spade-infer: interrupted; no output written");
            ExitCode::from(130)
        }
        Err(Failure::Error(e)) => {
            eprintln!("spade-infer: error: {}", spade_core::error::describe(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
