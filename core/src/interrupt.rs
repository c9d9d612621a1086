//! A process-wide stop request (Ctrl-C, SIGTERM), set by a binary's signal handler and checked
//! by the long loops of the libraries: spade-infer between model calls (and between the tiles of
//! one frame), spade-datagen while Blender renders a sequence, so that a signal ends a run within
//! a call and the run cleans up what it had not finished.
use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

pub fn request() {
    REQUESTED.store(true, Ordering::Relaxed);
}

pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}
