//! The configured data directory (`--data-dir`): lists volume files by extension and reads them, refusing any path
//! that resolves outside the directory (`..`, absolute paths, symlinks pointing out).

use super::{dicom, nifti, nrrd, Format, FormatError, ReadLimits, VolumeFile};
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// How deep [`DataDir::list`] descends, and how many files it returns at most.
const MAX_DEPTH: usize = 8;
const MAX_FILES: usize = 10_000;
/// Headers, NIfTI extensions and gzip framing on top of the voxel payload.
const FILE_SLACK: u64 = 16 << 20;

/// A DICOM slice file: named `*.dcm`, or starting with the DICM magic (after the preamble or without it). A DICOMDIR
/// index is not a slice.
fn is_dicom_file(name: &str, path: &Path) -> bool {
    if name.eq_ignore_ascii_case("DICOMDIR") || name.starts_with("._") {
        return false;
    }
    if name.to_ascii_lowercase().ends_with(".dcm") {
        return true;
    }
    let mut head = Vec::with_capacity(132);
    std::fs::File::open(path)
        .and_then(|f| f.take(132).read_to_end(&mut head))
        .is_ok()
        && dicom::looks_like_dicom(&head)
}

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

    /// The canonical path of `rel` (relative to the root), if it is inside the root.
    fn resolve_inside(&self, rel: &str) -> Result<PathBuf, FormatError> {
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
        Ok(canon)
    }

    /// The canonical path of `rel` (relative to the root), if it is a file inside the root.
    pub fn resolve(&self, rel: &str) -> Result<PathBuf, FormatError> {
        let canon = self.resolve_inside(rel)?;
        if !canon.is_file() {
            return Err(FormatError::Io {
                path: rel.to_string(),
                message: "not a regular file".into(),
            });
        }
        Ok(canon)
    }

    /// Relative paths (with `/`) of the files with a known extension and of the directories holding DICOM files
    /// (`.dcm`, or the DICM magic; the root itself is `.`), sorted. Entries that resolve outside the root are skipped.
    pub fn list(&self) -> Vec<String> {
        let mut out = Vec::new();
        self.walk(&self.root.clone(), "", 0, &mut out);
        out.sort();
        out
    }

    fn walk(&self, dir: &Path, prefix: &str, depth: usize, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        let mut dicom = false;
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
            } else if !dicom && is_dicom_file(&name, &canon) {
                dicom = true;
            }
        }
        if dicom && out.len() < MAX_FILES {
            out.push(if prefix.is_empty() {
                ".".into()
            } else {
                prefix.to_string()
            });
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

    /// Reads the DICOM series in the directory `rel`: its `.dcm` files and those with the DICM magic (not those of
    /// subdirectories). Every file must resolve inside the root; their number (at most `max_dim`) and total size (at
    /// most `max_bytes` plus slack) are checked before any is read.
    fn read_dicom_dir(&self, rel: &str, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
        let dir = self.resolve_inside(rel)?;
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .map_err(|e| io_err(&dir, e))?
            .flatten()
            .filter(|e| !e.file_type().is_ok_and(|t| t.is_dir()))
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .filter(|n| Format::from_file_name(n).is_none())
            .collect();
        names.sort();
        let max_total = limits.max_bytes.saturating_add(dicom::SERIES_SLACK);
        let mut series = Vec::new();
        let mut total = 0u64;
        for name in names {
            let file_rel = if rel == "." {
                name.clone()
            } else {
                format!("{rel}/{name}")
            };
            let path = self.resolve(&file_rel)?;
            if !is_dicom_file(&name, &path) {
                continue;
            }
            if series.len() >= limits.max_dim as usize {
                return Err(FormatError::Limit {
                    format: "dicom",
                    message: format!("`{rel}` holds more than {} DICOM files", limits.max_dim),
                });
            }
            total = total.saturating_add(std::fs::metadata(&path).map_err(|e| io_err(&path, e))?.len());
            if total > max_total {
                return Err(FormatError::Limit {
                    format: "dicom",
                    message: format!("the DICOM files in `{rel}` hold more than {max_total} bytes"),
                });
            }
            series.push(file_rel);
        }
        let mut files = Vec::with_capacity(series.len());
        let mut read = 0u64;
        for file_rel in series {
            // A file that grew since its size was taken is an error, not a longer read.
            let bytes = self.read_bytes(&file_rel, max_total.saturating_sub(read))?;
            read += bytes.len() as u64;
            files.push((file_rel, bytes));
        }
        dicom::read_series(files, limits)
    }

    /// Reads the volume file at `rel` (or the DICOM series in the directory `rel`); a detached NRRD's `data file:` is looked up next to the header, and must also
    /// be inside the root.
    pub fn read(&self, rel: &str, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
        if self.resolve_inside(rel)?.is_dir() {
            return self.read_dicom_dir(rel, limits);
        }
        let format = Format::from_file_name(rel).ok_or_else(|| FormatError::Unsupported {
            format: "file",
            what: format!("file type of `{rel}` (.nrrd, .nhdr, .nii, .nii.gz and directories of DICOM files are read)"),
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
            Format::Dicom => dicom::read_series(vec![(rel.to_string(), bytes)], limits),
            Format::Raw => Err(FormatError::Unsupported {
                format: "file",
                what: "raw files in the data directory (no dims)".into(),
            }),
        }
    }
}
