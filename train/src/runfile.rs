//! A run folder's files read back (config.json, state.json, epochs.csv, checkpoints), every error
//! naming the file: a damaged or missing file in a run being resumed or exported says which.
use std::path::Path;

/// The text of `path`, or an error naming it.
pub fn read_text(path: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// `path`'s JSON as a `T`, or an error naming it (missing, or not this run's format).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    serde_json::from_str(&read_text(path)?).map_err(|e| anyhow::anyhow!("{}: not this run's format: {e}", path.display()))
}

/// `path`'s weights loaded into `vs`, or an error naming it.
pub fn load_vars(vs: &mut tch::nn::VarStore, path: &Path) -> anyhow::Result<()> {
    vs.load(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_damaged_run_file_is_named() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("state.json");
        let e = read_json::<serde_json::Value>(&p).unwrap_err().to_string();
        assert!(e.contains("state.json"), "{e}");
        std::fs::write(&p, "{ \"epoch\": ").unwrap();
        let e = read_json::<serde_json::Value>(&p).unwrap_err().to_string();
        assert!(e.contains("state.json") && e.contains("not this run's format"), "{e}");
        std::fs::write(&p, "{ \"epoch\": 3 }").unwrap();
        assert_eq!(read_json::<serde_json::Value>(&p).unwrap()["epoch"], 3);
        let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let w = d.path().join("last.safetensors");
        std::fs::write(&w, b"not weights").unwrap();
        let e = load_vars(&mut vs, &w).unwrap_err().to_string();
        assert!(e.contains("last.safetensors"), "{e}");
    }
}
