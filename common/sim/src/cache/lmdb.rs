//! The LMDB layer of the cache (through `heed`): creating, opening, writing and hashing,
//! plus a check of the file's own header so that a truncated file is refused with an error
//! instead of faulting when its memory map is read past the end.

use super::format::*;
use crate::error::CacheError;
use heed::types::Bytes;
use heed::{Database, Env, EnvFlags, EnvOpenOptions};
use std::path::{Path, PathBuf};

/// Virtual size of the memory map when writing (the file only grows as data is written).
const WRITE_MAP_SIZE: usize = 1 << 40;
const LMDB_MAGIC: u32 = 0xBEEF_C0DE;

pub type Db = Database<Bytes, Bytes>;

fn lmdb_err(file: &Path) -> impl Fn(heed::Error) -> CacheError + '_ {
    move |e| CacheError::Lmdb { file: file.to_path_buf(), message: e.to_string() }
}

fn lock_path(p: &Path) -> PathBuf {
    let mut s = p.as_os_str().to_owned();
    s.push("-lock");
    PathBuf::from(s)
}

/// Removes a cache file and its lock file, ignoring absent files.
pub fn remove_files(p: &Path) {
    let _ = std::fs::remove_file(p);
    let _ = std::fs::remove_file(lock_path(p));
}

pub fn create(path: &Path) -> Result<Env, CacheError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| CacheError::Open { file: path.to_path_buf(), message: e.to_string() })?;
    }
    let mut opts = EnvOpenOptions::new();
    opts.map_size(WRITE_MAP_SIZE).max_dbs(4);
    // SAFETY: the file is new and private to this build until it is renamed into place.
    unsafe {
        opts.flags(EnvFlags::NO_SUB_DIR);
        opts.open(path)
    }
    .map_err(lmdb_err(path))
}

fn db(env: &Env, wtxn: &mut heed::RwTxn, name: &str, file: &Path) -> Result<Db, CacheError> {
    env.create_database(wtxn, Some(name)).map_err(lmdb_err(file))
}

pub fn put_scene(env: &Env, file: &Path, scene: u16, bytes: &[u8]) -> Result<(), CacheError> {
    let mut w = env.write_txn().map_err(lmdb_err(file))?;
    let d = db(env, &mut w, DB_SCENES, file)?;
    d.put(&mut w, &scene_key(scene), bytes).map_err(lmdb_err(file))?;
    w.commit().map_err(lmdb_err(file))
}

pub fn put_poses(env: &Env, file: &Path, scene: u16, first: u32, records: &[Vec<u8>]) -> Result<(), CacheError> {
    let mut w = env.write_txn().map_err(lmdb_err(file))?;
    let d = db(env, &mut w, DB_POSES, file)?;
    for (i, r) in records.iter().enumerate() {
        d.put(&mut w, &pose_key(scene, first + i as u32), r).map_err(lmdb_err(file))?;
    }
    w.commit().map_err(lmdb_err(file))
}

pub fn put_meta(env: &Env, file: &Path, meta: &CacheMeta) -> Result<(), CacheError> {
    let json = serde_json::to_vec(meta).map_err(|e| CacheError::Build(e.to_string()))?;
    let mut w = env.write_txn().map_err(lmdb_err(file))?;
    let d = db(env, &mut w, DB_META, file)?;
    d.put(&mut w, META_KEY, &json).map_err(lmdb_err(file))?;
    w.commit().map_err(lmdb_err(file))
}

/// Closes the environment and moves the finished file into place.
pub fn finish(env: Env, partial: &Path, path: &Path) -> Result<(), CacheError> {
    env.force_sync().map_err(lmdb_err(partial))?;
    let closing = env.prepare_for_closing();
    closing.wait();
    std::fs::rename(partial, path)
        .map_err(|e| CacheError::Open { file: path.to_path_buf(), message: format!("moving the finished cache into place: {e}") })?;
    let _ = std::fs::remove_file(lock_path(partial));
    let _ = std::fs::remove_file(lock_path(path));
    Ok(())
}

/// Checks that `path` is an LMDB file whose used pages are all present on disk.
pub fn check_file(path: &Path) -> Result<(), CacheError> {
    let corrupt = |problem: String| CacheError::Corrupt { file: path.to_path_buf(), problem };
    let md = std::fs::metadata(path).map_err(|e| CacheError::Open { file: path.to_path_buf(), message: e.to_string() })?;
    if md.is_dir() {
        return Err(CacheError::Open { file: path.to_path_buf(), message: "is a directory, expected a cache file".into() });
    }
    let len = md.len();
    let mut head = vec![0u8; 160];
    let mut f = std::fs::File::open(path).map_err(|e| CacheError::Open { file: path.to_path_buf(), message: e.to_string() })?;
    use std::io::{Read, Seek, SeekFrom};
    if len < 160 || f.read_exact(&mut head).is_err() {
        return Err(corrupt(format!("file of {len} bytes is too short for an LMDB header")));
    }
    let u32at = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let u64at = |b: &[u8], o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    // Page header (16 bytes), then the meta: magic, version, address, map size, two dbs
    // (48 bytes each; the free db's first field holds the page size), last page, txn id.
    if u32at(&head, 16) != LMDB_MAGIC {
        return Err(CacheError::NotACache { file: path.to_path_buf() });
    }
    let page = u32at(&head, 40) as u64;
    if !(512..=65536).contains(&page) || !page.is_power_of_two() {
        return Err(corrupt(format!("LMDB header names page size {page}")));
    }
    let mut metas = vec![(u64at(&head, 136), u64at(&head, 144))];
    let mut second = vec![0u8; 160];
    if len >= page + 160 && f.seek(SeekFrom::Start(page)).is_ok() && f.read_exact(&mut second).is_ok() && u32at(&second, 16) == LMDB_MAGIC {
        metas.push((u64at(&second, 136), u64at(&second, 144)));
    }
    let (last_pg, _) = metas.iter().copied().max_by_key(|m| m.1).unwrap();
    let need = (last_pg + 1).saturating_mul(page);
    if len < need {
        return Err(corrupt(format!("file is truncated: {len} bytes on disk, its last page ends at byte {need}")));
    }
    Ok(())
}

/// Opens an existing cache read-only (memory-mapped and shared by every reader).
pub fn open_read(path: &Path) -> Result<Env, CacheError> {
    check_file(path)?;
    let try_open = |flags: EnvFlags| {
        let mut opts = EnvOpenOptions::new();
        opts.map_size(1 << 20).max_dbs(4);
        // SAFETY: the file is opened read-only; writers replace caches by renaming a new file.
        unsafe {
            opts.flags(flags);
            opts.open(path)
        }
    };
    match try_open(EnvFlags::NO_SUB_DIR | EnvFlags::READ_ONLY) {
        Ok(env) => Ok(env),
        // A read-only folder cannot hold the lock file: read without locking.
        Err(heed::Error::Io(e)) if e.kind() == std::io::ErrorKind::PermissionDenied || e.raw_os_error() == Some(30) => {
            try_open(EnvFlags::NO_SUB_DIR | EnvFlags::READ_ONLY | EnvFlags::NO_LOCK).map_err(lmdb_err(path))
        }
        Err(e) => Err(CacheError::Open { file: path.to_path_buf(), message: e.to_string() }),
    }
}

pub fn open_db(env: &Env, file: &Path, name: &str) -> Result<Option<Db>, CacheError> {
    let r = env.read_txn().map_err(lmdb_err(file))?;
    let d = env.open_database::<Bytes, Bytes>(&r, Some(name)).map_err(lmdb_err(file))?;
    r.commit().map_err(lmdb_err(file))?;
    Ok(d)
}

pub fn read_meta(env: &Env, file: &Path) -> Result<CacheMeta, CacheError> {
    let d = open_db(env, file, DB_META)?.ok_or_else(|| CacheError::NotACache { file: file.to_path_buf() })?;
    let r = env.read_txn().map_err(lmdb_err(file))?;
    let bytes = d.get(&r, META_KEY).map_err(lmdb_err(file))?.ok_or_else(|| CacheError::NotACache { file: file.to_path_buf() })?;
    // Read the version first so that a newer layout is reported as a version mismatch.
    #[derive(serde::Deserialize)]
    struct Version {
        format_version: u32,
    }
    let v: Version =
        serde_json::from_slice(bytes).map_err(|e| CacheError::Corrupt { file: file.to_path_buf(), problem: format!("metadata: {e}") })?;
    if v.format_version != FORMAT_VERSION {
        return Err(CacheError::Version { file: file.to_path_buf(), found: v.format_version, expected: FORMAT_VERSION });
    }
    serde_json::from_slice(bytes).map_err(|e| CacheError::Corrupt { file: file.to_path_buf(), problem: format!("metadata: {e}") })
}

/// blake3 over every (key, value) of the scene and pose databases, in key order.
pub fn content_hash(env: &Env, file: &Path) -> Result<String, CacheError> {
    let mut h = blake3::Hasher::new();
    let r = env.read_txn().map_err(lmdb_err(file))?;
    for name in [DB_SCENES, DB_POSES] {
        h.update(name.as_bytes());
        if let Some(d) = env.open_database::<Bytes, Bytes>(&r, Some(name)).map_err(lmdb_err(file))? {
            for item in d.iter(&r).map_err(lmdb_err(file))? {
                let (k, v) = item.map_err(lmdb_err(file))?;
                h.update(&(k.len() as u64).to_le_bytes());
                h.update(k);
                h.update(&(v.len() as u64).to_le_bytes());
                h.update(v);
            }
        }
    }
    Ok(h.finalize().to_hex().to_string())
}
