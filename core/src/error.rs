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

/// An error and its causes on one line, as the command-line tools print it: each cause after a
/// `: `, left out where the message so far already ends with it (an [`Error::Io`] shows its
/// cause in its own message, and `{:#}` of an `anyhow::Error` would print it twice).
pub fn describe(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let t = c.to_string();
        if !t.is_empty() && !s.ends_with(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cause = c.source();
    }
    s
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("reading the clip")]
    struct Context(#[source] Error);

    #[test]
    fn a_described_error_names_its_file_and_each_cause_once() {
        let io = Error::io(
            "clip.mp4",
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
        );
        assert_eq!(describe(&io), "clip.mp4: no such file or folder");
        // A context above it adds its own words, and the cause is not repeated after them.
        assert_eq!(describe(&Context(io)), "reading the clip: clip.mp4: no such file or folder");
        // A cause the message does not already show is kept.
        let f = Error::format("a.png", "not a PNG");
        assert_eq!(describe(&Context(f)), "reading the clip: a.png: not a PNG");
    }
}
