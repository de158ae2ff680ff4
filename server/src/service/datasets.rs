//! The dataset store: metadata for every dataset, voxels for the resident ones, least-recently-used eviction under a
//! memory budget. Built-in datasets keep a generator, so their voxels can be evicted and regenerated on demand.
//! Without a store directory uploaded datasets have no other copy, so they are pinned: never evicted while listed,
//! and an upload the budget cannot hold next to them (and next to room for the largest regenerable dataset) is
//! refused ([`StoreError::BudgetFull`]). With one ([`DatasetStore::with_store_dir`], `--store-dir`) every upload is
//! written there before it is acknowledged, its voxels are read back after an eviction, and datasets stored there
//! by an earlier run or by another server sharing the directory are found by id.

use crate::service::presets;
use crate::service::request::{Background, CameraSpec, MaterialsSpec, TransferFunctionSpec};
use crate::service::store_dir::{self, StoreDir};
use serde::{Deserialize, Serialize};
use spectravol_shared::transfer::presets::{DataKind, Preset};
use std::collections::HashMap;
use std::fmt;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

/// Histogram bins over [`DatasetMeta::value_range`].
pub const HISTOGRAM_BINS: usize = 256;

pub use crate::formats::raw::{Endian, SourceDtype, StorageType};
/// Voxel storage, x fastest, then y, then z: the shared crate's type, so a dataset's voxels need no conversion
/// on their way to a renderer's volume.
pub use spectravol_shared::volume::VoxelData;

/// Everything known about a dataset without its voxels (also the metadata of a stored dataset's file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub id: String,
    pub name: String,
    pub dims: [u32; 3],
    /// Voxel spacing in mm.
    pub spacing: [f32; 3],
    /// Element type as supplied.
    pub dtype: SourceDtype,
    /// Element type as stored.
    pub storage: StorageType,
    /// Data units covered by the stored range: stored 0 is `value_range[0]`, the stored maximum (255 or 65535) is
    /// `value_range[1]`, linear in between. Transfer-function values are in these units.
    pub value_range: [f64; 2],
    /// Smallest and largest value actually present, in data units.
    pub data_range: [f64; 2],
    /// Voxel counts in [`HISTOGRAM_BINS`] equal bins over `value_range`.
    pub histogram: Vec<u64>,
    /// Voxel counts in [`HISTOGRAM_BINS`] equal bins over `data_range` (the values present): what presets and a
    /// transfer-function editor work from.
    pub data_histogram: Vec<u64>,
    /// `ct` (Hounsfield units), `mri` (another scan read from a medical file format) or `other`.
    pub data_kind: DataKind,
    /// For datasets that came without a transfer function: the preset their default one is (`GET /api/v1/presets`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_preset: Option<String>,
    pub builtin: bool,
    /// Bytes of stored voxels.
    pub voxel_bytes: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_transfer_function: Option<TransferFunctionSpec>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_materials: Option<MaterialsSpec>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_background: Option<Background>,
    /// Units of the data values (e.g. `HU`), where the source says.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_camera: Option<CameraSpec>,
    /// For datasets read from a volume file: how its orientation was applied, `RAS` (index axes along +x right,
    /// +y anterior, +z superior), `RAS (oblique, up to N° approximated)` or `file order` (no usable orientation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation: Option<String>,
}

impl DatasetMeta {
    pub fn voxel_count(&self) -> u64 {
        self.dims.iter().fold(1u64, |a, d| a.saturating_mul(u64::from(*d)))
    }

    /// Converts a value in data units to the stored scale (`0..=max_stored`), unclamped.
    pub fn data_to_stored(&self, v: f64) -> f64 {
        let [lo, hi] = self.value_range;
        let max = f64::from(self.storage.max_stored());
        if hi > lo {
            (v - lo) / (hi - lo) * max
        } else {
            0.0
        }
    }

    /// Physical extent in mm: dims x spacing.
    pub fn extent(&self) -> [f64; 3] {
        std::array::from_fn(|i| f64::from(self.dims[i]) * f64::from(self.spacing[i]))
    }
}

/// A dataset to add: from an upload, or what a built-in generator returns.
#[derive(Debug, Clone)]
pub struct NewDataset {
    pub name: String,
    pub dims: [u32; 3],
    pub spacing: [f32; 3],
    pub dtype: SourceDtype,
    /// See [`DatasetMeta::value_range`].
    pub value_range: [f64; 2],
    pub voxels: VoxelData,
    pub default_transfer_function: Option<TransferFunctionSpec>,
    pub default_materials: Option<MaterialsSpec>,
    pub default_background: Option<Background>,
    /// See [`DatasetMeta::units`].
    pub units: Option<String>,
    pub default_camera: Option<CameraSpec>,
    /// See [`DatasetMeta::orientation`].
    pub orientation: Option<String>,
}

impl NewDataset {
    /// A dataset named `name` from a file's volume, without defaults (the store derives them).
    pub fn from_file(file: crate::formats::VolumeFile, name: String) -> NewDataset {
        // The store requires u8 data to be stored as u8 and everything else as u16; scaled u8 data became u16.
        let dtype = match (&file.voxels, file.dtype) {
            (VoxelData::U16(_), SourceDtype::U8) => SourceDtype::U16,
            (_, d) => d,
        };
        NewDataset {
            name,
            dims: file.dims,
            spacing: file.spacing,
            dtype,
            value_range: file.value_range,
            voxels: file.voxels,
            default_transfer_function: None,
            default_materials: None,
            default_background: None,
            default_camera: None,
            units: file.units,
            orientation: Some(file.orientation.describe()),
        }
    }
}

/// Produces a built-in dataset; called at registration and again after its voxels were evicted.
pub type Generator = Arc<dyn Fn() -> Result<NewDataset, String> + Send + Sync>;

/// A resident dataset, as handed to a renderer. Holding it keeps the voxels alive even if the store evicts them.
#[derive(Debug, Clone)]
pub struct DatasetHandle {
    pub meta: Arc<DatasetMeta>,
    pub voxels: Arc<VoxelData>,
    /// [`ContentId::version`] of these voxels.
    pub content: u64,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreError {
    NotFound(String),
    /// Built-in datasets cannot be deleted.
    Builtin(String),
    AlreadyExists(String),
    /// The dataset alone is larger than the memory budget.
    OverBudget {
        bytes: u64,
        budget: u64,
    },
    Invalid(String),
    /// A built-in generator failed.
    Generator(String),
    /// The store directory could not be written or read.
    Storage(String),
    /// The budget cannot hold `bytes` more that may not be evicted: `held` bytes are taken by uploads kept in memory
    /// only (pinned) and uploads in progress, and `room` bytes are kept free for the largest dataset that can be
    /// regenerated (a built-in, a data-directory file or a stored upload), so that every listed dataset can render.
    BudgetFull {
        bytes: u64,
        held: u64,
        room: u64,
        budget: u64,
    },
    /// The store holds `max` uploads (uploads in progress included): `--max-datasets`.
    TooManyDatasets {
        max: usize,
    },
}

impl fmt::Display for StoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StoreError::NotFound(id) => write!(f, "no dataset `{id}`"),
            StoreError::Builtin(id) => write!(f, "dataset `{id}` is built in and cannot be deleted"),
            StoreError::AlreadyExists(id) => write!(f, "dataset `{id}` already exists"),
            StoreError::OverBudget { bytes, budget } => {
                write!(
                    f,
                    "dataset needs {bytes} bytes, more than the memory budget of {budget} bytes"
                )
            }
            StoreError::Invalid(m) => write!(f, "invalid dataset: {m}"),
            StoreError::Generator(m) => write!(f, "built-in dataset generator failed: {m}"),
            StoreError::Storage(m) => write!(f, "dataset store: {m}"),
            StoreError::BudgetFull {
                bytes,
                held,
                room,
                budget,
            } => write!(
                f,
                "the memory budget of {budget} bytes cannot hold this dataset's {bytes} bytes: uploads kept in memory \
                 (never evicted without --store-dir) and uploads in progress hold {held} bytes, and {room} bytes stay \
                 free for the largest built-in or stored dataset; delete an upload, or run the server with \
                 --store-dir (uploads then live on disk and are evicted from memory like built-ins)"
            ),
            StoreError::TooManyDatasets { max } => write!(
                f,
                "the store holds {max} uploaded datasets (uploads in progress included), the limit of \
                 --max-datasets; delete one first"
            ),
        }
    }
}

impl std::error::Error for StoreError {}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct StoreStats {
    pub datasets: usize,
    pub resident: usize,
    /// Voxels in memory, pinned uploads included.
    pub resident_bytes: u64,
    /// Of `resident_bytes`, uploads without another copy (memory-only store), which are never evicted.
    pub pinned_bytes: u64,
    /// Held for uploads in progress.
    pub reserved_bytes: u64,
    /// `resident_bytes + reserved_bytes`: what the budget is checked against.
    pub used_bytes: u64,
    pub budget_bytes: u64,
    /// Uploaded datasets (not built-ins or data-directory files), and their limit (`--max-datasets`).
    pub uploads: usize,
    pub max_uploads: usize,
}

/// Bytes of the memory budget (and a place under `--max-datasets`) held for an upload in progress: taken before its
/// body is read, so that concurrent uploads that each fit but not together are refused while they start, not
/// after their bodies came in; handed to [`DatasetStore::insert_reserved`], or given back when dropped.
pub struct Reservation {
    store: Arc<DatasetStore>,
    bytes: u64,
    active: bool,
}

impl Reservation {
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Gives the bytes and the place back, under the store's lock.
    fn release(&mut self, inner: &mut Inner) {
        if std::mem::replace(&mut self.active, false) {
            inner.reserved_bytes = inner.reserved_bytes.saturating_sub(self.bytes);
            inner.reserved_count = inner.reserved_count.saturating_sub(1);
        }
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        if self.active {
            let store = self.store.clone();
            self.release(&mut store.lock());
        }
    }
}

/// What a dataset's rendered frames may be cached under: see [`DatasetStore::content`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ContentId {
    /// Unique within this store: assigned whenever voxels are installed (upload, registration, and every
    /// regeneration after an eviction), never reused.
    pub version: u64,
    /// The dataset's content is fixed by its id for good, across evictions and restarts: built-ins generated by
    /// code. Not uploads (without a store directory ids start again at `ds-1` after a restart) or data-directory
    /// files (the file may change).
    pub immutable: bool,
}

/// Called with a dataset's id after its voxels left the store: deleted, or evicted (an upload is removed with
/// them, a built-in keeps its metadata and gets a new [`ContentId::version`] when regenerated). Runs without the
/// store's lock.
pub type DropListener = Arc<dyn Fn(&str) + Send + Sync>;

struct Entry {
    meta: Arc<DatasetMeta>,
    voxels: Option<Arc<VoxelData>>,
    generator: Option<Generator>,
    last_used: u64,
    content: u64,
    immutable: bool,
    /// A stored upload's file (`--store-dir`).
    file: Option<PathBuf>,
}

impl Entry {
    /// Without a generator the voxels have no other copy (an upload in a memory-only store): never evicted.
    fn pinned(&self) -> bool {
        self.generator.is_none()
    }

    fn resident_bytes(&self) -> u64 {
        self.voxels.as_ref().map_or(0, |v| v.byte_size())
    }
}

struct Inner {
    entries: HashMap<String, Entry>,
    clock: u64,
    resident_bytes: u64,
    /// Of `resident_bytes`, those of pinned entries ([`Entry::pinned`]).
    pinned_bytes: u64,
    /// Bytes reserved by uploads in progress ([`Reservation`]), not yet resident, and how many there are.
    reserved_bytes: u64,
    reserved_count: usize,
    next_upload: u64,
    next_content: u64,
}

impl Inner {
    /// Bytes kept free for the largest dataset that can be evicted and regenerated, so that it can always be
    /// loaded again next to the pinned uploads.
    fn regenerable_room(&self) -> u64 {
        self.entries
            .values()
            .filter(|e| !e.pinned())
            .map(|e| e.meta.voxel_bytes)
            .max()
            .unwrap_or(0)
    }

    /// Whether `bytes` more that cannot be evicted (a pinned upload, a reservation) fit under `budget` next to what
    /// is held already and the room kept for regenerable datasets.
    /// `own`: bytes of this request's own reservation, already in `reserved_bytes`.
    fn check_unevictable(&self, budget: u64, bytes: u64, own: u64) -> Result<(), StoreError> {
        let held = (self.pinned_bytes + self.reserved_bytes).saturating_sub(own);
        let room = self.regenerable_room();
        if held.saturating_add(bytes).saturating_add(room) > budget {
            return Err(StoreError::BudgetFull {
                bytes,
                held,
                room,
                budget,
            });
        }
        Ok(())
    }

    /// Uploads listed (built-ins and data-directory files apart).
    fn uploads(&self) -> usize {
        self.entries.values().filter(|e| !e.meta.builtin).count()
    }

    /// Whether one more upload fits under `max` (`own`: this upload's reservation is among the reserved ones).
    fn check_count(&self, max: usize, own: bool) -> Result<(), StoreError> {
        let taken = self.uploads() + self.reserved_count - usize::from(own);
        if taken >= max {
            return Err(StoreError::TooManyDatasets { max });
        }
        Ok(())
    }

    /// Takes `entry`'s voxels out of the byte counts.
    fn uncount(&mut self, entry: &Entry) {
        let bytes = entry.resident_bytes();
        self.resident_bytes = self.resident_bytes.saturating_sub(bytes);
        if entry.pinned() {
            self.pinned_bytes = self.pinned_bytes.saturating_sub(bytes);
        }
    }

    fn new_content(&mut self) -> u64 {
        self.next_content += 1;
        self.next_content
    }

    /// The entry of `id`, marked most recently used.
    fn touch(&mut self, id: &str) -> Result<&mut Entry, StoreError> {
        self.clock += 1;
        let clock = self.clock;
        let entry = self
            .entries
            .get_mut(id)
            .ok_or_else(|| StoreError::NotFound(id.to_string()))?;
        entry.last_used = clock;
        Ok(entry)
    }
}

/// Thread-safe; shared by the HTTP handlers and the render worker. Generators run without the lock held.
pub struct DatasetStore {
    inner: Mutex<Inner>,
    budget_bytes: u64,
    listeners: Mutex<Vec<DropListener>>,
    dir: Option<StoreDir>,
    /// Uploads held at most (`--max-datasets`).
    max_uploads: usize,
}

impl DatasetStore {
    /// A store in memory only: uploads get ids `ds-1`, `ds-2`, ..., are pinned in memory while listed (never
    /// evicted; one the budget cannot hold is refused) and are lost on restart.
    pub fn new(budget_bytes: u64) -> Self {
        DatasetStore {
            inner: Mutex::new(Inner {
                entries: HashMap::new(),
                clock: 0,
                resident_bytes: 0,
                pinned_bytes: 0,
                reserved_bytes: 0,
                reserved_count: 0,
                next_upload: 1,
                next_content: 0,
            }),
            budget_bytes,
            listeners: Mutex::new(Vec::new()),
            dir: None,
            max_uploads: usize::MAX,
        }
    }

    /// At most `max` uploaded datasets (uploads in progress included); more are refused
    /// ([`StoreError::TooManyDatasets`]). Built-ins and data-directory files do not count.
    pub fn with_max_uploads(mut self, max: usize) -> Self {
        self.max_uploads = max;
        self
    }

    /// Holds `bytes` of the budget and a place for an upload in progress (see [`Reservation`]), evicting what can
    /// be loaded again to make room; refused when the budget cannot hold them next to the pinned uploads, the other
    /// reservations and room for the largest regenerable dataset, or when `--max-datasets` is reached.
    pub fn reserve(self: &Arc<Self>, bytes: u64) -> Result<Reservation, StoreError> {
        self.check_budget(bytes)?;
        let mut inner = self.lock();
        inner.check_count(self.max_uploads, false)?;
        inner.check_unevictable(self.budget_bytes, bytes, 0)?;
        inner.reserved_bytes += bytes;
        inner.reserved_count += 1;
        let evicted = Self::evict_to_budget(&mut inner, self.budget_bytes, "");
        drop(inner);
        self.notify(&evicted);
        Ok(Reservation {
            store: self.clone(),
            bytes,
            active: true,
        })
    }

    /// A store whose uploads are durable in `dir`: each gets an unguessable id (`ds-` and 32 hex digits), is
    /// written there before it is added, and its voxels are read again after an eviction. Datasets already in `dir`
    /// are indexed now (metadata only; voxels on first use); ones added later by another server sharing `dir` are
    /// found when asked for by id or when the list is read.
    pub fn with_store_dir(budget_bytes: u64, dir: StoreDir) -> Self {
        let store = DatasetStore {
            dir: Some(dir),
            ..DatasetStore::new(budget_bytes)
        };
        store.index_store_dir();
        store
    }

    /// The store directory, if any.
    pub fn store_dir(&self) -> Option<&StoreDir> {
        self.dir.as_ref()
    }

    /// Indexes every stored dataset not yet known; returns how many are known from the directory in all.
    pub fn index_store_dir(&self) -> usize {
        let Some(dir) = &self.dir else { return 0 };
        let ids = match dir.ids() {
            Ok(ids) => ids,
            Err(e) => {
                tracing::error!(dir = %dir.root().display(), "cannot list the store directory: {e}");
                return 0;
            }
        };
        let mut known = 0;
        for id in ids {
            if self.lock().entries.contains_key(&id) || self.index_stored(&id).is_some() {
                known += 1;
            }
        }
        known
    }

    /// Adds stored `id` from the directory (metadata only), if it is there and not known yet.
    fn index_stored(&self, id: &str) -> Option<Arc<DatasetMeta>> {
        let dir = self.dir.as_ref()?;
        let path = dir.path_of(id)?;
        let meta = match dir.read_meta(id) {
            Ok(Some(meta)) => meta,
            Ok(None) => return None,
            Err(e) => {
                tracing::warn!(dataset = id, "stored dataset unreadable, skipped: {e}");
                return None;
            }
        };
        let meta = DatasetMeta { builtin: false, ..meta };
        let mut inner = self.lock();
        if let Some(e) = inner.entries.get(id) {
            return Some(e.meta.clone());
        }
        let generator = stored_generator(path.clone());
        let (meta, _) = Self::install(
            &mut inner,
            self.budget_bytes,
            meta,
            None,
            Some(generator),
            false,
            Some(path),
        );
        tracing::info!(dataset = id, "indexed stored dataset");
        Some(meta)
    }

    /// Forgets a stored dataset whose file another server deleted; whether it did.
    fn forget_if_file_gone(&self, id: &str) -> bool {
        let file = self.lock().entries.get(id).and_then(|e| e.file.clone());
        let Some(file) = file else { return false };
        if file.exists() {
            return false;
        }
        let removed = {
            let mut inner = self.lock();
            match inner.entries.get(id) {
                Some(e) if e.file.as_ref() == Some(&file) => inner.entries.remove(id).map(|entry| {
                    inner.uncount(&entry);
                }),
                _ => None,
            }
        };
        if removed.is_some() {
            tracing::info!(dataset = id, "stored dataset deleted elsewhere: forgotten");
            self.notify(&[id.to_string()]);
        }
        removed.is_some()
    }

    /// Registers `listener` for every dataset whose voxels leave the store from now on (the frame cache purges
    /// that dataset's frames).
    pub fn on_drop(&self, listener: DropListener) {
        self.listeners.lock().unwrap_or_else(|e| e.into_inner()).push(listener);
    }

    /// Tells the listeners; the caller must not hold the store's lock.
    fn notify(&self, ids: &[String]) {
        if ids.is_empty() {
            return;
        }
        let listeners = self.listeners.lock().unwrap_or_else(|e| e.into_inner()).clone();
        for id in ids {
            for l in &listeners {
                l(id);
            }
        }
    }

    /// Whether `version` is still the content of `id` and its voxels are resident (no eviction, deletion or
    /// regeneration since it was read): a frame rendered from it may be cached.
    pub fn is_current(&self, id: &str, version: u64) -> bool {
        self.lock()
            .entries
            .get(id)
            .is_some_and(|e| e.content == version && e.voxels.is_some())
    }

    /// The identity of `id`'s current content, for caching frames rendered from it.
    pub fn content(&self, id: &str) -> Option<ContentId> {
        self.lock().entries.get(id).map(|e| ContentId {
            version: e.content,
            immutable: e.immutable,
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave the map half-updated (each update is a single insert or
        // remove), so a poisoned lock is safe to keep using.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a built-in dataset under `id`, generating it now. Its generator must give the same dataset every
    /// time (its frames are cached as immutable, see [`ContentId::immutable`]).
    pub fn register_builtin(&self, id: &str, generator: Generator) -> Result<Arc<DatasetMeta>, StoreError> {
        self.register_generated(id, generator, true)
    }

    /// Registers a dataset read from a file under `id`, reading it now. Like a built-in it cannot be deleted and is
    /// read again after an eviction; the file may have changed by then, so its content is not immutable.
    pub fn register_file(&self, id: &str, generator: Generator) -> Result<Arc<DatasetMeta>, StoreError> {
        self.register_generated(id, generator, false)
    }

    fn register_generated(
        &self,
        id: &str,
        generator: Generator,
        immutable: bool,
    ) -> Result<Arc<DatasetMeta>, StoreError> {
        if self.lock().entries.contains_key(id) {
            return Err(StoreError::AlreadyExists(id.to_string()));
        }
        let new = run_generator(&generator)?;
        let (meta, voxels) = build(id.to_string(), new, true)?;
        self.check_budget(meta.voxel_bytes)?;
        let mut inner = self.lock();
        if inner.entries.contains_key(id) {
            return Err(StoreError::AlreadyExists(id.to_string()));
        }
        let (meta, evicted) = Self::install(
            &mut inner,
            self.budget_bytes,
            meta,
            Some(voxels),
            Some(generator),
            immutable,
            None,
        );
        drop(inner);
        self.notify(&evicted);
        Ok(meta)
    }

    /// Adds an uploaded dataset under a fresh id (written to the store directory first, if there is one). Either the
    /// whole dataset is added or nothing is.
    pub fn insert(&self, new: NewDataset) -> Result<Arc<DatasetMeta>, StoreError> {
        self.insert_if(new, |_| true)?
            .ok_or_else(|| StoreError::Invalid("the insertion was declined".into()))
    }

    /// [`Self::insert`], unless `commit`, called with the new id under the store's lock once the dataset is built
    /// and just before it is added, declines: then nothing is added and the answer is `Ok(None)`. An upload ties its
    /// insertion to its request this way, so that a request that has already been answered with an error does not
    /// add its dataset afterwards. `commit` must not call back into the store.
    pub fn insert_if(
        &self,
        new: NewDataset,
        commit: impl FnOnce(&str) -> bool,
    ) -> Result<Option<Arc<DatasetMeta>>, StoreError> {
        self.insert_reserved(new, None, commit)
    }

    /// [`Self::insert_if`] for an upload that holds `reservation` ([`Self::reserve`]): its bytes and place become
    /// the dataset's.
    pub fn insert_reserved(
        &self,
        new: NewDataset,
        mut reservation: Option<Reservation>,
        commit: impl FnOnce(&str) -> bool,
    ) -> Result<Option<Arc<DatasetMeta>>, StoreError> {
        let bytes = new.voxels.byte_size();
        let own = reservation.as_ref().map_or(0, |r| r.bytes);
        let own_place = reservation.is_some();
        self.check_budget(bytes)?;
        {
            let inner = self.lock();
            inner.check_count(self.max_uploads, own_place)?;
            if self.dir.is_none() {
                // Pinned (no other copy): it must fit next to the other pinned uploads and leave room for the
                // largest dataset that can be regenerated.
                inner.check_unevictable(self.budget_bytes, bytes, own)?;
            }
        }
        // Histogram etc. are computed before taking the lock; the id is assigned under it.
        let (meta, voxels) = build(String::new(), new, false)?;
        if let Some(dir) = &self.dir {
            // Written before the lock is taken (it may be a gigabyte); 128 random bits do not collide, with this
            // store's other uploads or with another server's in the same directory.
            let meta = DatasetMeta {
                id: store_dir::random_id(),
                ..meta
            };
            let path = dir
                .save(&meta, &voxels)
                .map_err(|e| StoreError::Storage(format!("cannot write dataset `{}`: {e}", meta.id)))?;
            let mut inner = self.lock();
            let counted = inner.check_count(self.max_uploads, own_place);
            if counted.is_err() || !commit(&meta.id) {
                drop(inner);
                if let Err(e) = dir.remove(&meta.id) {
                    tracing::error!(dataset = %meta.id, "declined upload's file not removed: {e}");
                }
                return counted.map(|()| None);
            }
            if let Some(r) = reservation.as_mut() {
                r.release(&mut inner);
            }
            let generator = stored_generator(path.clone());
            let (meta, evicted) = Self::install(
                &mut inner,
                self.budget_bytes,
                meta,
                Some(voxels),
                Some(generator),
                false,
                Some(path),
            );
            drop(inner);
            self.notify(&evicted);
            return Ok(Some(meta));
        }
        let mut inner = self.lock();
        // Checked again under the lock: another upload may have been added since.
        inner.check_count(self.max_uploads, own_place)?;
        inner.check_unevictable(self.budget_bytes, bytes, own)?;
        let id = loop {
            let candidate = format!("ds-{}", inner.next_upload);
            inner.next_upload += 1;
            if !inner.entries.contains_key(&candidate) {
                break candidate;
            }
        };
        if !commit(&id) {
            return Ok(None);
        }
        if let Some(r) = reservation.as_mut() {
            r.release(&mut inner);
        }
        let meta = DatasetMeta { id, ..meta };
        let (meta, evicted) = Self::install(&mut inner, self.budget_bytes, meta, Some(voxels), None, false, None);
        drop(inner);
        self.notify(&evicted);
        Ok(Some(meta))
    }

    fn check_budget(&self, bytes: u64) -> Result<(), StoreError> {
        if bytes > self.budget_bytes {
            Err(StoreError::OverBudget {
                bytes,
                budget: self.budget_bytes,
            })
        } else {
            Ok(())
        }
    }

    /// Adds the entry and evicts others to the budget; returns the entry and the ids evicted (to notify).
    fn install(
        inner: &mut Inner,
        budget: u64,
        meta: DatasetMeta,
        voxels: Option<Arc<VoxelData>>,
        generator: Option<Generator>,
        immutable: bool,
        file: Option<PathBuf>,
    ) -> (Arc<DatasetMeta>, Vec<String>) {
        let meta = Arc::new(meta);
        inner.clock += 1;
        if let Some(v) = &voxels {
            inner.resident_bytes += v.byte_size();
            if generator.is_none() {
                inner.pinned_bytes += v.byte_size();
            }
        }
        let id = meta.id.clone();
        let content = inner.new_content();
        inner.entries.insert(
            id.clone(),
            Entry {
                meta: meta.clone(),
                voxels,
                generator,
                last_used: inner.clock,
                content,
                immutable,
                file,
            },
        );
        let evicted = Self::evict_to_budget(inner, budget, &id);
        (meta, evicted)
    }

    /// Evicts least recently used voxels that can be loaded again until the budget holds (reservations included),
    /// never the entry `keep` and never a pinned upload; returns the evicted ids.
    fn evict_to_budget(inner: &mut Inner, budget: u64, keep: &str) -> Vec<String> {
        let mut evicted = Vec::new();
        while inner.resident_bytes + inner.reserved_bytes > budget {
            let victim = inner
                .entries
                .iter()
                .filter(|(id, e)| e.voxels.is_some() && !e.pinned() && id.as_str() != keep)
                .min_by_key(|(_, e)| e.last_used)
                .map(|(id, _)| id.clone());
            let Some(id) = victim else { break };
            let Some(entry) = inner.entries.get_mut(&id) else { break };
            let bytes = entry.resident_bytes();
            entry.voxels = None;
            inner.resident_bytes = inner.resident_bytes.saturating_sub(bytes);
            tracing::info!(dataset = %id, bytes, "evicted dataset voxels (regenerated or read again on demand)");
            evicted.push(id);
        }
        evicted
    }

    /// Every dataset; with a store directory, also those another server stored there since (and without those it
    /// deleted).
    pub fn list(&self) -> Vec<Arc<DatasetMeta>> {
        if self.dir.is_some() {
            self.index_store_dir();
            let stored: Vec<String> = self
                .lock()
                .entries
                .iter()
                .filter(|(_, e)| e.file.is_some())
                .map(|(id, _)| id.clone())
                .collect();
            for id in stored {
                self.forget_if_file_gone(&id);
            }
        }
        let inner = self.lock();
        let mut all: Vec<_> = inner.entries.values().map(|e| e.meta.clone()).collect();
        all.sort_by(|a, b| b.builtin.cmp(&a.builtin).then_with(|| a.id.cmp(&b.id)));
        all
    }

    /// The dataset's metadata. With a store directory an id not known in memory is looked up there (another
    /// server sharing it may have stored it), and a stored dataset whose file is gone (deleted by another server) is
    /// forgotten.
    pub fn meta(&self, id: &str) -> Option<Arc<DatasetMeta>> {
        let known = self.lock().entries.get(id).map(|e| e.meta.clone());
        if self.dir.is_none() {
            return known;
        }
        match known {
            Some(_) if self.forget_if_file_gone(id) => None,
            Some(meta) => Some(meta),
            None => self.index_stored(id),
        }
    }

    pub fn is_resident(&self, id: &str) -> bool {
        self.lock().entries.get(id).is_some_and(|e| e.voxels.is_some())
    }

    /// The dataset with its voxels, regenerating a built-in whose voxels were evicted (CPU work: call it from the
    /// render worker or a blocking thread, not from async code).
    pub fn get(&self, id: &str) -> Result<DatasetHandle, StoreError> {
        if self.dir.is_some() && !self.lock().entries.contains_key(id) {
            self.index_stored(id);
        }
        let generator = {
            let mut inner = self.lock();
            let entry = inner.touch(id)?;
            if let Some(v) = &entry.voxels {
                return Ok(DatasetHandle {
                    meta: entry.meta.clone(),
                    voxels: v.clone(),
                    content: entry.content,
                });
            }
            entry
                .generator
                .clone()
                .ok_or_else(|| StoreError::NotFound(id.to_string()))?
        };
        tracing::info!(
            dataset = id,
            "loading voxels not in memory (a built-in regenerated, a data file or a stored upload read)"
        );
        let new = run_generator(&generator)?;
        let (_, voxels) = build(id.to_string(), new, true)?;
        let mut inner = self.lock();
        let entry = inner.touch(id)?;
        let meta = entry.meta.clone();
        if let Some(v) = &entry.voxels {
            // Another caller regenerated it meanwhile; use theirs.
            return Ok(DatasetHandle {
                meta,
                voxels: v.clone(),
                content: entry.content,
            });
        }
        entry.voxels = Some(voxels.clone());
        // New voxels, new identity: a file may have changed since it was last read.
        let content = inner.new_content();
        if let Some(entry) = inner.entries.get_mut(id) {
            entry.content = content;
        }
        inner.resident_bytes += voxels.byte_size();
        let evicted = Self::evict_to_budget(&mut inner, self.budget_bytes, id);
        drop(inner);
        self.notify(&evicted);
        Ok(DatasetHandle { meta, voxels, content })
    }

    /// Deletes an uploaded dataset, and its file in the store directory; built-ins are refused.
    pub fn remove(&self, id: &str) -> Result<Arc<DatasetMeta>, StoreError> {
        if self.dir.is_some() && !self.lock().entries.contains_key(id) {
            // Stored by another server sharing the directory: deleted here all the same.
            self.index_stored(id);
        }
        let (removed, file) = self.remove_locked(id)?;
        if let (Some(dir), Some(_)) = (&self.dir, file) {
            if let Err(e) = dir.remove(id) {
                tracing::error!(dataset = id, "cannot remove the stored dataset's file: {e}");
            }
        }
        self.notify(std::slice::from_ref(&removed.id));
        Ok(removed)
    }

    fn remove_locked(&self, id: &str) -> Result<(Arc<DatasetMeta>, Option<PathBuf>), StoreError> {
        let mut inner = self.lock();
        match inner.entries.get(id) {
            None => Err(StoreError::NotFound(id.to_string())),
            Some(e) if e.meta.builtin => Err(StoreError::Builtin(id.to_string())),
            Some(_) => {
                let entry = inner
                    .entries
                    .remove(id)
                    .ok_or_else(|| StoreError::NotFound(id.to_string()))?;
                inner.uncount(&entry);
                Ok((entry.meta, entry.file))
            }
        }
    }

    pub fn stats(&self) -> StoreStats {
        let inner = self.lock();
        StoreStats {
            datasets: inner.entries.len(),
            resident: inner.entries.values().filter(|e| e.voxels.is_some()).count(),
            resident_bytes: inner.resident_bytes,
            pinned_bytes: inner.pinned_bytes,
            reserved_bytes: inner.reserved_bytes,
            used_bytes: inner.resident_bytes + inner.reserved_bytes,
            budget_bytes: self.budget_bytes,
            uploads: inner.uploads(),
            max_uploads: self.max_uploads,
        }
    }
}

/// Reads a stored dataset's voxels again after an eviction (or for the first time after indexing).
fn stored_generator(path: PathBuf) -> Generator {
    Arc::new(move || store_dir::load(&path))
}

fn run_generator(generator: &Generator) -> Result<NewDataset, StoreError> {
    // A generator comes from another crate; a panic in it must not take down the caller (a request or the worker).
    match catch_unwind(AssertUnwindSafe(|| generator())) {
        Ok(r) => r.map_err(StoreError::Generator),
        Err(_) => Err(StoreError::Generator("generator panicked".into())),
    }
}

/// Validates a new dataset and computes its metadata.
fn build(id: String, new: NewDataset, builtin: bool) -> Result<(DatasetMeta, Arc<VoxelData>), StoreError> {
    if new.dims.contains(&0) {
        return Err(StoreError::Invalid("dims must be > 0".into()));
    }
    if new.spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(StoreError::Invalid("spacing must be finite and > 0".into()));
    }
    if new.value_range.iter().any(|v| !v.is_finite()) || new.value_range[0] > new.value_range[1] {
        return Err(StoreError::Invalid("value range must be finite and ordered".into()));
    }
    let count = new.dims.iter().fold(1u64, |a, d| a.saturating_mul(u64::from(*d)));
    if count != new.voxels.len() as u64 {
        return Err(StoreError::Invalid(format!(
            "dims give {count} voxels, data has {}",
            new.voxels.len()
        )));
    }
    if StorageType::of(&new.voxels) != new.dtype.storage() {
        return Err(StoreError::Invalid(format!(
            "{:?} data must be stored as {:?}",
            new.dtype,
            new.dtype.storage()
        )));
    }
    let storage = StorageType::of(&new.voxels);
    let max = storage.max_stored();
    // Counts per stored value (at most 65536), binned twice below.
    let mut counts = vec![0u64; max as usize + 1];
    match &new.voxels {
        VoxelData::U8(v) => v.iter().for_each(|s| counts[usize::from(*s)] += 1),
        VoxelData::U16(v) => v.iter().for_each(|s| counts[usize::from(*s)] += 1),
    }
    let mut histogram = vec![0u64; HISTOGRAM_BINS];
    for (s, &c) in counts.iter().enumerate() {
        histogram[(s * HISTOGRAM_BINS) / (max as usize + 1)] += c;
    }
    let lo = counts.iter().position(|&c| c > 0).unwrap_or(0);
    let hi = counts.iter().rposition(|&c| c > 0).unwrap_or(0);
    let mut data_histogram = vec![0u64; HISTOGRAM_BINS];
    for (s, &c) in counts.iter().enumerate().take(hi + 1).skip(lo) {
        data_histogram[((s - lo) * HISTOGRAM_BINS) / (hi - lo + 1)] += c;
    }
    let [r0, r1] = new.value_range;
    let to_data = |s: usize| r0 + (r1 - r0) * s as f64 / f64::from(max);
    let data_range = [to_data(lo), to_data(hi)];
    let data_kind = presets::data_kind(new.units.as_deref(), data_range, new.orientation.as_deref());
    // A dataset without a transfer function gets the preset of its kind, made from its histogram.
    let (default_transfer_function, default_preset) = match new.default_transfer_function {
        Some(tf) => (Some(tf), None),
        None => {
            let preset = Preset::default_for(data_kind);
            let made = presets::summary(&data_histogram, data_range, data_kind, new.dims, new.spacing)
                .and_then(|data| preset.transfer_function(&data));
            match made {
                Ok(tf) => (Some(presets::tf_spec(&tf)), Some(preset.name().to_string())),
                // Only an inconsistent histogram fails; the job's grey ramp then stands in.
                Err(_) => (None, None),
            }
        }
    };
    let meta = DatasetMeta {
        id,
        name: new.name,
        dims: new.dims,
        spacing: new.spacing,
        dtype: new.dtype,
        storage,
        value_range: new.value_range,
        data_range,
        histogram,
        data_histogram,
        data_kind,
        default_preset,
        builtin,
        voxel_bytes: new.voxels.byte_size(),
        default_transfer_function,
        default_materials: new.default_materials,
        default_background: new.default_background,
        units: new.units,
        default_camera: new.default_camera,
        orientation: new.orientation,
    };
    Ok((meta, Arc::new(new.voxels)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn cube(n: u32, name: &str) -> NewDataset {
        let count = (n * n * n) as usize;
        NewDataset {
            name: name.into(),
            dims: [n, n, n],
            spacing: [1.0; 3],
            dtype: SourceDtype::U8,
            value_range: [0.0, 255.0],
            voxels: VoxelData::U8((0..count).map(|i| (i % 256) as u8).collect()),
            default_transfer_function: None,
            default_materials: None,
            default_background: None,
            units: None,
            default_camera: None,
            orientation: None,
        }
    }

    #[test]
    fn a_declined_insert_adds_nothing_and_evicts_nothing() {
        let store = DatasetStore::new(9000);
        let kept = store.insert(cube(16, "kept")).unwrap();
        let mut offered = None;
        let declined = store
            .insert_if(cube(16, "declined"), |id| {
                offered = Some(id.to_string());
                false
            })
            .unwrap();
        assert!(declined.is_none());
        assert!(offered.is_some_and(|id| store.meta(&id).is_none()));
        assert_eq!(store.list().len(), 1);
        assert!(store.is_resident(&kept.id), "a declined insert evicted another dataset");
        let accepted = store.insert_if(cube(2, "accepted"), |_| true).unwrap().unwrap();
        assert!(store.meta(&accepted.id).is_some());
    }

    #[test]
    fn with_a_store_dir_eviction_frees_memory_only() {
        let dir = std::env::temp_dir().join(format!("spectravol-evict-test-{}", store_dir::random_id()));
        // The budget holds one of the two.
        let store = DatasetStore::with_store_dir(5000, StoreDir::open(&dir).unwrap());
        let a = store.insert(cube(16, "a")).unwrap();
        let b = store.insert(cube(16, "b")).unwrap();
        assert!(!store.is_resident(&a.id) && store.is_resident(&b.id));
        assert_eq!(store.list().len(), 2);
        // Read back from its file, evicting the other in turn.
        let back = store.get(&a.id).unwrap();
        assert_eq!(back.voxels.as_ref(), &cube(16, "a").voxels);
        assert!(store.is_resident(&a.id) && !store.is_resident(&b.id));
        assert!(store.get(&b.id).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn insert_get_remove() {
        let store = DatasetStore::new(1 << 20);
        let meta = store.insert(cube(8, "a")).unwrap();
        assert_eq!(meta.voxel_bytes, 512);
        assert_eq!(meta.histogram.iter().sum::<u64>(), 512);
        assert_eq!(meta.data_range, [0.0, 255.0]);
        let h = store.get(&meta.id).unwrap();
        assert_eq!(h.voxels.len(), 512);
        assert_eq!(store.stats().resident_bytes, 512);
        store.remove(&meta.id).unwrap();
        assert_eq!(
            store.stats(),
            StoreStats {
                datasets: 0,
                resident: 0,
                resident_bytes: 0,
                pinned_bytes: 0,
                reserved_bytes: 0,
                used_bytes: 0,
                budget_bytes: 1 << 20,
                uploads: 0,
                max_uploads: usize::MAX,
            }
        );
        assert_eq!(
            store.get(&meta.id).unwrap_err(),
            StoreError::NotFound(meta.id.to_string())
        );
    }

    #[test]
    fn builtins_evict_and_regenerate() {
        // Room for two of the 512-byte built-ins.
        let store = DatasetStore::new(1100);
        let calls = Arc::new(AtomicUsize::new(0));
        let c = calls.clone();
        store
            .register_builtin(
                "cube",
                Arc::new(move || {
                    c.fetch_add(1, Ordering::SeqCst);
                    Ok(cube(8, "Cube"))
                }),
            )
            .unwrap();
        assert_eq!(calls.load(Ordering::SeqCst), 1);
        assert!(store
            .remove("cube")
            .is_err_and(|e| e == StoreError::Builtin("cube".into())));
        store.register_builtin("b", Arc::new(|| Ok(cube(8, "B")))).unwrap();
        store.register_builtin("c", Arc::new(|| Ok(cube(8, "C")))).unwrap();
        // The third pushed the least recently used out; its metadata stays.
        assert!(!store.is_resident("cube"));
        assert!(store.meta("cube").is_some());
        // Using it regenerates it and evicts the least recently used other built-in.
        let h = store.get("cube").unwrap();
        assert_eq!(h.voxels.len(), 512);
        assert_eq!(calls.load(Ordering::SeqCst), 2);
        assert!(!store.is_resident("b") && store.is_resident("c"));
        assert_eq!(store.stats().resident_bytes, 1024);
    }

    #[test]
    fn memory_only_uploads_are_pinned_and_refused_when_the_budget_cannot_hold_them() {
        // Two 512-byte built-ins; room for the built-ins (one at a time) and 1000 bytes of uploads.
        let store = DatasetStore::new(1512);
        store.register_builtin("a", Arc::new(|| Ok(cube(8, "A")))).unwrap();
        store.register_builtin("b", Arc::new(|| Ok(cube(8, "B")))).unwrap();
        let up = store.insert(cube(9, "729 bytes")).unwrap();
        // The upload pushed a built-in out, never the other way round.
        assert!(store.is_resident(&up.id));
        for _ in 0..3 {
            for id in ["a", "b"] {
                assert_eq!(store.get(id).unwrap().voxels.len(), 512);
                assert!(store.is_resident(&up.id), "a built-in evicted the upload");
            }
        }
        assert!(store.stats().resident_bytes <= 1512);
        // 729 + 343 + 512 of room for a built-in > 1512: refused, and nothing evicted for it.
        let err = store.insert(cube(7, "343 bytes")).unwrap_err();
        assert_eq!(
            err,
            StoreError::BudgetFull {
                bytes: 343,
                held: 729,
                room: 512,
                budget: 1512
            }
        );
        assert!(err.to_string().contains("--store-dir"), "{err}");
        assert_eq!(store.list().len(), 3);
        // Deleting the upload makes room again.
        store.remove(&up.id).unwrap();
        let small = store.insert(cube(7, "343 bytes")).unwrap();
        assert!(store.get(&small.id).is_ok());
    }

    #[test]
    fn content_versions_and_drop_listeners() {
        // Room for one of the two built-ins.
        let store = DatasetStore::new(1000);
        let dropped = Arc::new(Mutex::new(Vec::<String>::new()));
        let d = dropped.clone();
        store.on_drop(Arc::new(move |id| d.lock().unwrap().push(id.to_string())));
        store
            .register_builtin("cube", Arc::new(|| Ok(cube(8, "Cube"))))
            .unwrap();
        let builtin = store.content("cube").unwrap();
        assert!(builtin.immutable);
        assert!(store.is_current("cube", builtin.version));
        // Another built-in pushes the first one's voxels out: notified, no longer current.
        store
            .register_builtin("other", Arc::new(|| Ok(cube(8, "Other"))))
            .unwrap();
        let other = store.content("other").unwrap();
        assert_ne!(other.version, builtin.version);
        assert_eq!(*dropped.lock().unwrap(), vec!["cube".to_string()]);
        assert!(!store.is_current("cube", builtin.version));
        // Regenerated: new content; the other is evicted (and notified) in turn, keeping its metadata.
        let h = store.get("cube").unwrap();
        assert_eq!(Some(h.content), store.content("cube").map(|c| c.version));
        assert_ne!(h.content, builtin.version);
        assert_eq!(dropped.lock().unwrap().last(), Some(&"other".to_string()));
        assert!(!store.is_current("other", other.version));
        // Uploads are not immutable; a file-backed dataset is not either; deletion notifies.
        let store = DatasetStore::new(1 << 20);
        let d = dropped.clone();
        store.on_drop(Arc::new(move |id| d.lock().unwrap().push(id.to_string())));
        store
            .register_file("file:a.nrrd", Arc::new(|| Ok(cube(4, "a"))))
            .unwrap();
        assert!(!store.content("file:a.nrrd").unwrap().immutable);
        let up = store.insert(cube(4, "x")).unwrap();
        assert!(!store.content(&up.id).unwrap().immutable);
        store.remove(&up.id).unwrap();
        assert_eq!(dropped.lock().unwrap().last(), Some(&up.id));
    }

    #[test]
    fn over_budget_and_invalid_rejected() {
        let store = DatasetStore::new(100);
        assert!(matches!(store.insert(cube(8, "x")), Err(StoreError::OverBudget { .. })));
        let mut bad = cube(2, "x");
        bad.dims = [3, 2, 2];
        let store = DatasetStore::new(1 << 20);
        assert!(matches!(store.insert(bad), Err(StoreError::Invalid(_))));
        assert_eq!(store.stats().datasets, 0);
    }

    #[test]
    fn generator_panic_is_an_error() {
        let store = DatasetStore::new(1 << 20);
        let r = store.register_builtin("boom", Arc::new(|| panic!("generator bug")));
        assert!(matches!(r, Err(StoreError::Generator(_))));
        assert!(store.meta("boom").is_none());
    }
}
