//! The durable dataset store (`--store-dir`): one file per uploaded dataset, `<id>.svol`, written atomically
//! (temporary file, fsync, rename, fsync of the directory) before the upload is answered, indexed at start-up and
//! whenever a dataset id is not known in memory (so several servers sharing the directory see each other's
//! uploads), read again after its voxels were evicted, and removed on delete.
//!
//! A file is the line `spectravol-dataset 1`, the length of the metadata (u64, little-endian), the metadata
//! ([`DatasetMeta`] as JSON) and the stored voxels (u8, or u16 little-endian), x fastest.

use crate::service::datasets::{DatasetMeta, NewDataset, StorageType, VoxelData};
use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"spectravol-dataset 1\n";
const EXTENSION: &str = "svol";
/// Metadata larger than this is a corrupt file (a histogram and a few transfer-function points take a few KiB).
const MAX_META_BYTES: u64 = 16 << 20;

/// Whether `id` names a stored upload (`ds-` and 32 lowercase hex digits): only such ids are looked up on disk, so
/// no request can name another path.
pub fn is_stored_id(id: &str) -> bool {
    id.strip_prefix("ds-")
        .is_some_and(|h| h.len() == 32 && h.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)))
}

/// A fresh unguessable id: `ds-` and 128 random bits from the OS.
pub fn random_id() -> String {
    let mut bytes = [0u8; 16];
    let from_os = File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes));
    if from_os.is_err() {
        // No /dev/urandom (not Unix): std's RandomState is seeded from the OS's generator too.
        use std::hash::{BuildHasher, Hasher};
        for (i, chunk) in bytes.chunks_mut(8).enumerate() {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_usize(i);
            h.write_u128(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos()),
            );
            chunk.copy_from_slice(&h.finish().to_le_bytes());
        }
    }
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    format!("ds-{hex}")
}

/// The directory of stored datasets.
#[derive(Debug, Clone)]
pub struct StoreDir {
    root: PathBuf,
}

impl StoreDir {
    /// Opens (creating it if missing) the directory and checks that files can be created in it.
    pub fn open(root: &Path) -> io::Result<StoreDir> {
        fs::create_dir_all(root)?;
        let probe = root.join(format!(".probe-{}", std::process::id()));
        File::create(&probe)?;
        fs::remove_file(&probe)?;
        Ok(StoreDir {
            root: root.to_path_buf(),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Whether files can still be created in the directory (it may have been removed, remounted read-only or
    /// filled up since the start): creates, writes and removes a probe file, which listings skip.
    pub fn check_writable(&self) -> io::Result<()> {
        let probe = self.root.join(format!(".probe-{}", random_id()));
        let result = File::create_new(&probe).and_then(|mut f| f.write_all(b"ready"));
        let _ = fs::remove_file(&probe);
        result
    }

    /// The file of `id`; `None` unless [`is_stored_id`].
    pub fn path_of(&self, id: &str) -> Option<PathBuf> {
        is_stored_id(id).then(|| self.root.join(format!("{id}.{EXTENSION}")))
    }

    /// Writes the dataset under `meta.id` atomically: nothing is visible under the final name until all of it is on
    /// disk.
    pub fn save(&self, meta: &DatasetMeta, voxels: &VoxelData) -> io::Result<PathBuf> {
        let path = self
            .path_of(&meta.id)
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, format!("`{}` is not a stored id", meta.id)))?;
        let tmp = self.root.join(format!(".tmp-{}-{}", meta.id, std::process::id()));
        let written = (|| {
            let header = serde_json::to_vec(meta).map_err(io::Error::other)?;
            let mut w = BufWriter::with_capacity(1 << 20, File::create(&tmp)?);
            w.write_all(MAGIC)?;
            w.write_all(&(header.len() as u64).to_le_bytes())?;
            w.write_all(&header)?;
            match voxels {
                VoxelData::U8(v) => w.write_all(v)?,
                VoxelData::U16(v) => {
                    for chunk in v.chunks(1 << 16) {
                        let bytes: Vec<u8> = chunk.iter().flat_map(|s| s.to_le_bytes()).collect();
                        w.write_all(&bytes)?;
                    }
                }
            }
            let file = w.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
            fs::rename(&tmp, &path)?;
            sync_dir(&self.root)
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(&tmp);
            return Err(e);
        }
        Ok(path)
    }

    /// The metadata of stored `id`: `Ok(None)` when there is no such file.
    pub fn read_meta(&self, id: &str) -> io::Result<Option<DatasetMeta>> {
        let Some(path) = self.path_of(id) else {
            return Ok(None);
        };
        match File::open(&path) {
            Ok(f) => {
                let meta = read_header(&mut BufReader::new(f))?;
                if meta.id != id {
                    return Err(invalid(format!("{} holds dataset `{}`", path.display(), meta.id)));
                }
                Ok(Some(meta))
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Every stored id (files named `<id>.svol`).
    pub fn ids(&self) -> io::Result<Vec<String>> {
        let mut ids = Vec::new();
        for entry in fs::read_dir(&self.root)? {
            let name = entry?.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Some(id) = name.strip_suffix(&format!(".{EXTENSION}")) {
                if is_stored_id(id) {
                    ids.push(id.to_string());
                }
            }
        }
        ids.sort();
        Ok(ids)
    }

    /// Removes the file of `id`; a file already gone is not an error.
    pub fn remove(&self, id: &str) -> io::Result<()> {
        let Some(path) = self.path_of(id) else {
            return Ok(());
        };
        match fs::remove_file(&path) {
            Ok(()) => sync_dir(&self.root),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(e),
        }
    }
}

/// Reads a whole stored dataset back, as [`NewDataset`] (its voxels as stored, its value range and defaults).
pub fn load(path: &Path) -> Result<NewDataset, String> {
    let read = || -> io::Result<NewDataset> {
        let mut r = BufReader::with_capacity(1 << 20, File::open(path)?);
        let meta = read_header(&mut r)?;
        let expected = meta.voxel_bytes;
        if expected != meta.voxel_count().saturating_mul(storage_size(meta.storage)) {
            return Err(invalid("voxel bytes disagree with dims".into()));
        }
        let mut bytes = Vec::with_capacity(usize::try_from(expected).map_err(|e| invalid(e.to_string()))?);
        r.by_ref().take(expected).read_to_end(&mut bytes)?;
        if bytes.len() as u64 != expected || r.read(&mut [0u8; 1])? != 0 {
            return Err(invalid(format!("expected {expected} bytes of voxels")));
        }
        let voxels = match meta.storage {
            StorageType::U8 => VoxelData::U8(bytes),
            StorageType::U16 => VoxelData::U16(
                bytes
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect(),
            ),
        };
        Ok(NewDataset {
            name: meta.name,
            dims: meta.dims,
            spacing: meta.spacing,
            dtype: meta.dtype,
            value_range: meta.value_range,
            voxels,
            default_transfer_function: meta.default_transfer_function,
            default_materials: meta.default_materials,
            default_background: meta.default_background,
            units: meta.units,
            default_camera: meta.default_camera,
            orientation: meta.orientation,
        })
    };
    read().map_err(|e| format!("{}: {e}", path.display()))
}

fn storage_size(s: StorageType) -> u64 {
    match s {
        StorageType::U8 => 1,
        StorageType::U16 => 2,
    }
}

fn read_header(r: &mut impl Read) -> io::Result<DatasetMeta> {
    let mut magic = [0u8; MAGIC.len()];
    r.read_exact(&mut magic)?;
    if magic != MAGIC {
        return Err(invalid("not a spectravol dataset file".into()));
    }
    let mut len = [0u8; 8];
    r.read_exact(&mut len)?;
    let len = u64::from_le_bytes(len);
    if len > MAX_META_BYTES {
        return Err(invalid(format!("metadata of {len} bytes")));
    }
    let mut header = vec![0u8; len as usize];
    r.read_exact(&mut header)?;
    serde_json::from_slice(&header).map_err(|e| invalid(format!("metadata: {e}")))
}

fn invalid(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, message)
}

/// Makes a rename or removal in `dir` durable.
fn sync_dir(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::datasets::SourceDtype;

    #[test]
    fn ids_are_random_and_checked() {
        let (a, b) = (random_id(), random_id());
        assert!(is_stored_id(&a) && is_stored_id(&b), "{a} {b}");
        assert_ne!(a, b);
        for bad in [
            "ds-1",
            "ds-../../etc/passwd",
            "head",
            "ds-0123456789ABCDEF0123456789abcdef",
            "",
        ] {
            assert!(!is_stored_id(bad), "{bad}");
        }
    }

    #[test]
    fn a_saved_dataset_reads_back() {
        let dir = std::env::temp_dir().join(format!("spectravol-store-test-{}", random_id()));
        let store = StoreDir::open(&dir).unwrap();
        let id = random_id();
        let meta = DatasetMeta {
            id: id.clone(),
            name: "saved".into(),
            dims: [3, 2, 1],
            spacing: [1.0, 2.0, 0.5],
            dtype: SourceDtype::I16,
            storage: StorageType::U16,
            value_range: [-32768.0, 32767.0],
            data_range: [-1.0, 5.0],
            histogram: vec![1; 4],
            data_histogram: vec![2; 4],
            data_kind: spectravol_shared::transfer::presets::DataKind::Ct,
            default_preset: Some("ct-skin".into()),
            builtin: false,
            voxel_bytes: 12,
            default_transfer_function: None,
            default_materials: None,
            default_background: None,
            units: Some("HU".into()),
            default_camera: None,
            orientation: Some("RAS".into()),
        };
        let voxels = VoxelData::U16(vec![0, 1, 2, 65535, 4, 5]);
        let path = store.save(&meta, &voxels).unwrap();
        assert_eq!(store.ids().unwrap(), vec![id.clone()]);
        assert_eq!(store.read_meta(&id).unwrap(), Some(meta.clone()));
        let back = load(&path).unwrap();
        assert_eq!(back.voxels, voxels);
        assert_eq!((back.units.as_deref(), back.dims), (Some("HU"), [3, 2, 1]));
        // No temporary file is left behind.
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        // A truncated file is refused.
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        assert!(load(&path).is_err());
        store.remove(&id).unwrap();
        store.remove(&id).unwrap();
        assert!(store.read_meta(&id).unwrap().is_none());
        assert!(store.read_meta("ds-1").unwrap().is_none());
        let _ = fs::remove_dir_all(&dir);
    }
}
