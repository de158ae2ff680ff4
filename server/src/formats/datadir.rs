//! The configured data directory (`--data-dir`): lists volume files by extension and reads them, refusing any path
//! that resolves outside the directory (`..`, absolute paths, symlinks pointing out).

use super::{nifti, nrrd, Format, FormatError, ReadLimits, VolumeFile};
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// How deep [`DataDir::list`] descends, and how many files it returns at most.
const MAX_DEPTH: usize = 8;
const MAX_FILES: usize = 10_000;
/// Headers, NIfTI extensions and gzip framing on top of the voxel payload.
const FILE_SLACK: u64 = 16 << 20;

#[derive(Debug, Clone)]
pub struct DataDir {
    /// Canonical: every resolved path must start with it.
    root: PathBuf,
}

fn io_err(path: &Path, e: std::io::Error) -> FormatError {
    FormatError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

impl DataDir {
    pub fn open(path: &Path) -> Result<Self, FormatError> {
        let root = path.canonicalize().map_err(|e| io_err(path, e))?;
        if !root.is_dir() {
            return Err(FormatError::Io {
                path: path.display().to_string(),
                message: "not a directory".into(),
            });
        }
        Ok(DataDir { root })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The canonical path of `rel` (relative to the root), if it is a file inside the root.
    pub fn resolve(&self, rel: &str) -> Result<PathBuf, FormatError> {
        let outside = || FormatError::OutsideDataDir(rel.to_string());
        let p = Path::new(rel);
        // Refuse absolute and prefixed paths outright; `..` is allowed only if the result stays inside (checked
        // after canonicalization, which also resolves symlinks).
        if p.components()
            .any(|c| matches!(c, Component::RootDir | Component::Prefix(_)))
        {
            return Err(outside());
        }
        let full = self.root.join(p);
        let canon = full.canonicalize().map_err(|e| io_err(&full, e))?;
        if !canon.starts_with(&self.root) {
            return Err(outside());
        }
        if !canon.is_file() {
            return Err(FormatError::Io {
                path: rel.to_string(),
                message: "not a regular file".into(),
            });
        }
        Ok(canon)
    }

    /// Relative paths (with `/`) of the files with a known extension, sorted. Entries that resolve outside the root
    /// are skipped.
    pub fn list(&self) -> Vec<String> {
        let mut out = Vec::new();
        self.walk(&self.root.clone(), "", 0, &mut out);
        out.sort();
        out
    }

    fn walk(&self, dir: &Path, prefix: &str, depth: usize, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries.flatten() {
            if out.len() >= MAX_FILES {
                return;
            }
            let Some(name) = entry.file_name().to_str().map(str::to_string) else {
                continue;
            };
            let rel = if prefix.is_empty() {
                name.clone()
            } else {
                format!("{prefix}/{name}")
            };
            let Ok(canon) = self.resolve_any(&rel) else { continue };
            if canon.is_dir() {
                // Symlinked directories inside the root could loop; only real directories are descended.
                let real_dir = entry.file_type().is_ok_and(|t| t.is_dir());
                if real_dir && depth + 1 < MAX_DEPTH {
                    self.walk(&canon, &rel, depth + 1, out);
                }
            } else if Format::from_file_name(&name).is_some() {
                out.push(rel);
            }
        }
    }

    fn resolve_any(&self, rel: &str) -> Result<PathBuf, FormatError> {
        let full = self.root.join(rel);
        let canon = full.canonicalize().map_err(|e| io_err(&full, e))?;
        if canon.starts_with(&self.root) {
            Ok(canon)
        } else {
            Err(FormatError::OutsideDataDir(rel.to_string()))
        }
    }

    /// Reads at most `max` bytes of the file at `rel`; a larger file is an error, not a truncated read.
    pub fn read_bytes(&self, rel: &str, max: u64) -> Result<Vec<u8>, FormatError> {
        let path = self.resolve(rel)?;
        let file = std::fs::File::open(&path).map_err(|e| io_err(&path, e))?;
        let len = file.metadata().map_err(|e| io_err(&path, e))?.len();
        if len > max {
            return Err(FormatError::Limit {
                format: "file",
                message: format!("`{rel}` has {len} bytes, more than the limit of {max}"),
            });
        }
        let mut buf = Vec::with_capacity(len as usize);
        file.take(max).read_to_end(&mut buf).map_err(|e| io_err(&path, e))?;
        Ok(buf)
    }

    /// Reads the volume file at `rel`; a detached NRRD's `data file:` is looked up next to the header, and must also
    /// be inside the root.
    pub fn read(&self, rel: &str, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
        let format = Format::from_file_name(rel).ok_or_else(|| FormatError::Unsupported {
            format: "file",
            what: format!("file type of `{rel}` (.nrrd, .nhdr, .nii, .nii.gz are read)"),
        })?;
        let bytes = self.read_bytes(rel, limits.max_bytes.saturating_add(FILE_SLACK))?;
        match format {
            Format::Nrrd => {
                let parent = Path::new(rel).parent().unwrap_or(Path::new(""));
                let load = |name: &str, max: u64| {
                    let target = parent.join(name);
                    let target = target
                        .to_str()
                        .ok_or_else(|| FormatError::OutsideDataDir(name.to_string()))?;
                    self.read_bytes(target, max)
                };
                nrrd::read_nrrd(&bytes, limits, Some(&load))
            }
            Format::Nifti => nifti::read_nifti(&bytes, limits),
            Format::Raw => Err(FormatError::Unsupported {
                format: "file",
                what: "raw files in the data directory (no dims)".into(),
            }),
        }
    }
}
