//! The committed fixture dataset (fixtures/tiny, made by `make fixture`) stays valid: the other
//! crates' tests build on it.

use spade_core::dataset::{Manifest, SequenceMeta, Split};
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use std::path::Path;

#[test]
fn the_fixture_dataset_is_complete_and_valid() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/tiny");
    let m = Manifest::load(&root).unwrap();
    m.check_files(&root).unwrap();
    assert_eq!(m.sequences.len(), 4);
    assert!(m.failures.is_empty());
    assert!(m.split(Split::Test).count() >= 1 && m.split(Split::Train).count() >= 1);
    for s in &m.sequences {
        let dir = root.join(&s.path);
        assert_eq!((s.frames, s.width, s.height), (8, 64, 64));
        let meta = SequenceMeta::load(&dir).unwrap();
        assert_eq!(meta.frames, 8);
        assert!((meta.camera.angular_displacement_deg - s.motion_deg).abs() < 1e-9);
        let flows = ImageFolder::open(dir.join("flow")).unwrap();
        assert_eq!(flows.len(), 8);
        let f = Flow::read(&flows.files()[3]).unwrap();
        assert_eq!((f.width, f.height), (64, 64));
        assert!(
            f.data.iter().any(|p| p[0] != 0.0 || p[1] != 0.0),
            "the camera moves, so the flow is not all zero"
        );
    }
}
