use std::path::{Path, PathBuf};

/// Every error names the file it is about and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    #[error("{}: non-finite value {value} at x={x}, y={y}, channel {channel}", path.display())]
    NonFinite {
        path: PathBuf,
        x: usize,
        y: usize,
        channel: usize,
        value: f32,
    },
    #[error("`{tool}` not found ({why}); run `scripts/bootstrap.sh infer` (or `make demo`) to install it")]
    MissingTool { tool: String, why: String },
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }
    pub fn format(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
    }
}
