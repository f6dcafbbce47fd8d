//! Why an output was refused: one variant per concern, each message saying
//! what to do instead.

use std::fmt;
use std::path::PathBuf;

/// Why an output was refused; each says what to do instead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutputError {
    /// A file output's path ends in `/`.
    TrailingSlash { flag: String, path: PathBuf },
    /// The path is `/`, `..` or empty.
    NoFileName { flag: String, path: PathBuf },
    /// The path is a symbolic link.
    Symlink { flag: String, path: PathBuf, target: PathBuf },
    /// A folder stands where the file goes.
    FolderWhereFileGoes { flag: String, path: PathBuf },
    /// A file stands where the folder goes.
    FileWhereFolderGoes { flag: String, path: PathBuf },
    /// A parent of the path is a file.
    ParentNotFolder { flag: String, path: PathBuf, parent: PathBuf },
    /// The file exists and the command was not told to replace it.
    Exists { flag: String, path: PathBuf, advice: String },
    /// The folder holds entries and the command was not told to replace or continue.
    NotEmpty { flag: String, path: PathBuf, entries: Vec<String>, advice: String },
    /// The file exists and is read-only.
    ReadOnly { flag: String, path: PathBuf },
    /// A name inside a folder output leaves the folder.
    Outside { path: PathBuf, name: String },
    /// A side file written without being reserved when the output opened.
    NotReserved { path: PathBuf },
}

impl fmt::Display for OutputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TrailingSlash { flag, path } => write!(
                f,
                "{flag} {} ends in '/', so it names a folder, but a file is written there; name the file, such as \
                 {}result.json",
                path.display(),
                path.display()
            ),
            Self::NoFileName { flag, path } => {
                write!(f, "{flag} '{}' names no file or folder; give a path with a name", path.display())
            }
            Self::Symlink { flag, path, target } => write!(
                f,
                "{flag} {} is a symbolic link (to {}); outputs are never written through a link, which would \
                 replace it; pass the target itself, or another {flag}",
                path.display(),
                target.display()
            ),
            Self::FolderWhereFileGoes { flag, path } => write!(
                f,
                "{flag} {} is a folder, but a file is written there; name a file inside it, such as {}",
                path.display(),
                path.join("result.json").display()
            ),
            Self::FileWhereFolderGoes { flag, path } => {
                write!(f, "{flag} {} is a file, but a folder is written there; choose another {flag}", path.display())
            }
            Self::ParentNotFolder { flag, path, parent } => {
                write!(f, "{flag} {} cannot be written: {} is a file, not a folder", path.display(), parent.display())
            }
            Self::Exists { flag, path, advice } => {
                write!(f, "{flag} {} already exists and is not replaced; {advice}", path.display())
            }
            Self::NotEmpty { flag, path, entries, advice } => {
                let shown = entries.iter().take(3).cloned().collect::<Vec<_>>().join(", ");
                write!(
                    f,
                    "{flag} {} already holds {} entries ({shown}{}), and nothing there is replaced; {advice}",
                    path.display(),
                    entries.len(),
                    if entries.len() > 3 { ", ..." } else { "" }
                )
            }
            Self::ReadOnly { flag, path } => {
                write!(f, "{flag} {} is read-only; make it writable, or choose another {flag}", path.display())
            }
            Self::Outside { path, name } => {
                write!(f, "'{name}' is not a plain name inside the output folder {}", path.display())
            }
            Self::NotReserved { path } => {
                write!(
                    f,
                    "{} was not reserved when its output opened (a bug: reserve side files up front)",
                    path.display()
                )
            }
        }
    }
}

impl std::error::Error for OutputError {}
