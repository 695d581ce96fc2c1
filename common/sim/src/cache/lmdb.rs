//! The LMDB layer of the cache (through `heed`): creating, opening, writing and hashing,
//! plus a structural check of the file (`check_file`: its header, its length and every
//! B-tree page LMDB will follow) so that a truncated or corrupted file is refused with an
//! error instead of faulting when LMDB follows a damaged pointer out of its memory map.

use super::format::*;
use crate::durable::kill_point;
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
    w.commit().map_err(lmdb_err(file))?;
    kill_point("cache/scene_written");
    Ok(())
}

pub fn put_poses(env: &Env, file: &Path, scene: u16, first: u32, records: &[Vec<u8>]) -> Result<(), CacheError> {
    let mut w = env.write_txn().map_err(lmdb_err(file))?;
    let d = db(env, &mut w, DB_POSES, file)?;
    for (i, r) in records.iter().enumerate() {
        d.put(&mut w, &pose_key(scene, first + i as u32), r).map_err(lmdb_err(file))?;
    }
    w.commit().map_err(lmdb_err(file))?;
    kill_point("cache/poses_written");
    Ok(())
}

pub fn put_meta(env: &Env, file: &Path, meta: &CacheMeta) -> Result<(), CacheError> {
    let json = serde_json::to_vec(meta).map_err(|e| CacheError::Build(e.to_string()))?;
    let mut w = env.write_txn().map_err(lmdb_err(file))?;
    let d = db(env, &mut w, DB_META, file)?;
    d.put(&mut w, META_KEY, &json).map_err(lmdb_err(file))?;
    w.commit().map_err(lmdb_err(file))?;
    kill_point("cache/meta_written");
    Ok(())
}

/// Closes the environment and moves the finished file into place.
pub fn finish(env: Env, partial: &Path, path: &Path) -> Result<(), CacheError> {
    env.force_sync().map_err(lmdb_err(partial))?;
    let closing = env.prepare_for_closing();
    closing.wait();
    kill_point("cache/synced");
    std::fs::rename(partial, path)
        .map_err(|e| CacheError::Open { file: path.to_path_buf(), message: format!("moving the finished cache into place: {e}") })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::durable::sync_dir(dir).map_err(|e| CacheError::Open { file: dir.to_path_buf(), message: format!("syncing: {e}") })?;
    }
    kill_point("cache/renamed");
    let _ = std::fs::remove_file(lock_path(partial));
    let _ = std::fs::remove_file(lock_path(path));
    Ok(())
}

/// LMDB's page header (`mp_pgno`, `mp_pad`, `mp_flags`, `mp_lower`, `mp_upper`), bytes.
const PAGE_HEADER: u64 = 16;
const P_BRANCH: u16 = 0x01;
const P_LEAF: u16 = 0x02;
const P_OVERFLOW: u16 = 0x04;
const P_META: u16 = 0x08;
const F_BIGDATA: u16 = 0x01;
const F_SUBDATA: u16 = 0x02;
/// An empty tree's root.
const P_INVALID: u64 = u64::MAX;
/// LMDB's on-disk format version (`MDB_DATA_VERSION` of the vendored library).
const LMDB_DATA_VERSION: u32 = 1;
/// Deeper than any B-tree a cache can hold (a depth of 10 at two keys per page already
/// holds a thousand records).
const MAX_DEPTH: u16 = 32;

/// One tree to walk: its root, its depth, and whether its leaves may name sub-databases
/// (the main tree, whose records are the named databases).
struct Tree {
    root: u64,
    depth: u16,
    main: bool,
}

/// Checks, before LMDB reads it, that `path` is an LMDB file whose used pages are all on
/// disk and whose B-trees are sound: every page pointer of the snapshot LMDB will read
/// names a page inside the file, of the kind its place in the tree wants, with its own
/// number in its header; every record lies inside its page or its overflow pages; no page
/// is reached twice. LMDB trusts its page pointers, so a flipped byte in a branch or leaf
/// page made it read outside its memory map (a segfault); this walk turns that into a
/// `CacheError::Corrupt` naming the page. It reads only the tree's pages and the first
/// page of each overflow record, not the records themselves: a flipped byte inside a
/// record is found by its decoding (`Cache::open`) or the content hash (`Cache::verify`).
pub fn check_file(path: &Path) -> Result<(), CacheError> {
    use std::os::unix::fs::FileExt;
    let corrupt = |problem: String| CacheError::Corrupt { file: path.to_path_buf(), problem };
    let md = std::fs::metadata(path).map_err(|e| CacheError::Open { file: path.to_path_buf(), message: e.to_string() })?;
    if md.is_dir() {
        return Err(CacheError::Open { file: path.to_path_buf(), message: "is a directory, expected a cache file".into() });
    }
    let len = md.len();
    let f = std::fs::File::open(path).map_err(|e| CacheError::Open { file: path.to_path_buf(), message: e.to_string() })?;
    let read = |off: u64, buf: &mut [u8]| -> Result<(), CacheError> {
        f.read_exact_at(buf, off).map_err(|e| corrupt(format!("reading {} bytes at offset {off}: {e}", buf.len())))
    };
    let u16at = |b: &[u8], o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
    let u32at = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let u64at = |b: &[u8], o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    if len < 160 {
        return Err(corrupt(format!("file of {len} bytes is too short for an LMDB header")));
    }
    // The two meta pages: page header, then magic, version, address, map size, the free
    // and main trees (48 bytes each; the free tree's first field holds the page size), the
    // last page and the transaction id.
    let mut head = vec![0u8; 160];
    read(0, &mut head)?;
    if u32at(&head, 16) != LMDB_MAGIC {
        return Err(CacheError::NotACache { file: path.to_path_buf() });
    }
    let page = u32at(&head, 40) as u64;
    if !(512..=65536).contains(&page) || !page.is_power_of_two() {
        return Err(corrupt(format!("LMDB header names page size {page}")));
    }
    if len < page + 160 {
        return Err(corrupt(format!("file of {len} bytes is too short for its second LMDB meta page")));
    }
    let mut second = vec![0u8; 160];
    read(page, &mut second)?;
    let mut metas = Vec::new();
    for (i, m) in [head, second].into_iter().enumerate() {
        if u16at(&m, 10) & P_META == 0 || u32at(&m, 16) != LMDB_MAGIC {
            return Err(corrupt(format!("LMDB meta page {i} is damaged (flags or magic)")));
        }
        if u32at(&m, 20) != LMDB_DATA_VERSION {
            return Err(corrupt(format!("LMDB meta page {i} names data format {}, expected {LMDB_DATA_VERSION}", u32at(&m, 20))));
        }
        metas.push(m);
    }
    // LMDB reads the snapshot of the newer transaction (meta 0 on a tie).
    let m = &metas[usize::from(u64at(&metas[0], 144) < u64at(&metas[1], 144))];
    let last_pg = u64at(m, 136);
    let need = last_pg.saturating_add(1).saturating_mul(page);
    if len < need {
        return Err(corrupt(format!("file is truncated: {len} bytes on disk, its last page ends at byte {need}")));
    }
    let main = Tree { root: u64at(m, 128), depth: u16at(m, 94), main: true };
    if u16at(m, 92) != 0 {
        return Err(corrupt(format!("the main tree has flags {:#x}, an essg cache uses none", u16at(m, 92))));
    }
    let in_file = |pg: u64| (2..=last_pg).contains(&pg);
    let mut seen = vec![false; (last_pg + 1) as usize];
    let mut buf = vec![0u8; page as usize];
    let mut trees = vec![main];
    while let Some(tree) = trees.pop() {
        if tree.root == P_INVALID {
            continue;
        }
        if tree.depth == 0 || tree.depth > MAX_DEPTH {
            return Err(corrupt(format!("a tree of depth {} (root page {})", tree.depth, tree.root)));
        }
        // Pages to visit, with their level (1 at the root; leaves at the tree's depth).
        let mut stack = vec![(tree.root, 1u16)];
        while let Some((pg, level)) = stack.pop() {
            let bad = |what: String| corrupt(format!("page {pg}: {what}"));
            if !in_file(pg) {
                return Err(bad(format!("a page pointer outside the file's pages 2..={last_pg}")));
            }
            if std::mem::replace(&mut seen[pg as usize], true) {
                return Err(bad("reached twice in the trees".into()));
            }
            read(pg * page, &mut buf)?;
            let b = &buf[..];
            if u64at(b, 0) != pg {
                return Err(bad(format!("its header names page {}", u64at(b, 0))));
            }
            let flags = u16at(b, 10);
            let leaf = level == tree.depth;
            let want = if leaf { P_LEAF } else { P_BRANCH };
            if flags != want {
                return Err(bad(format!("flags {flags:#x} where the tree wants a {} page", if leaf { "leaf" } else { "branch" })));
            }
            let (lower, upper) = (u16at(b, 12) as u64, u16at(b, 14) as u64);
            if lower < PAGE_HEADER || !lower.is_multiple_of(2) || lower > upper || upper > page {
                return Err(bad(format!("free-space bounds {lower}..{upper} in a page of {page} bytes")));
            }
            let n = ((lower - PAGE_HEADER) / 2) as usize;
            if n == 0 && level > 1 {
                return Err(bad("an empty page inside a tree".into()));
            }
            for i in 0..n {
                let off = u16at(b, PAGE_HEADER as usize + 2 * i) as u64;
                if off < upper || !off.is_multiple_of(2) || off + 8 > page {
                    return Err(bad(format!("record {i} at offset {off}, outside the page's records {upper}..{page}")));
                }
                let o = off as usize;
                let (lo, hi, nflags, ksize) = (u16at(b, o) as u64, u16at(b, o + 2) as u64, u16at(b, o + 4), u16at(b, o + 6) as u64);
                let data = off + 8 + ksize;
                if data > page {
                    return Err(bad(format!("record {i}: a key of {ksize} bytes runs past the page")));
                }
                if !leaf {
                    stack.push((lo | hi << 16 | (nflags as u64) << 32, level + 1));
                    continue;
                }
                let dsize = lo | hi << 16;
                if nflags & !(F_BIGDATA | F_SUBDATA) != 0 || (nflags & F_SUBDATA != 0 && (!tree.main || nflags & F_BIGDATA != 0)) {
                    return Err(bad(format!("record {i}: flags {nflags:#x}")));
                }
                if nflags & F_BIGDATA != 0 {
                    if data + 8 > page {
                        return Err(bad(format!("record {i}: its overflow page number runs past the page")));
                    }
                    let ov = u64at(b, data as usize);
                    if !in_file(ov) {
                        return Err(bad(format!("record {i}: overflow page {ov} outside the file's pages 2..={last_pg}")));
                    }
                    let mut h = [0u8; 16];
                    read(ov * page, &mut h)?;
                    let pages = u32at(&h, 12) as u64;
                    if u64at(&h, 0) != ov || u16at(&h, 10) != P_OVERFLOW || pages == 0 || ov + pages - 1 > last_pg {
                        return Err(bad(format!("record {i}: overflow page {ov} is damaged (header or page count {pages})")));
                    }
                    if dsize > pages * page - PAGE_HEADER {
                        return Err(bad(format!("record {i}: {dsize} bytes do not fit its {pages} overflow pages")));
                    }
                    if std::mem::replace(&mut seen[ov as usize], true) {
                        return Err(bad(format!("record {i}: overflow page {ov} reached twice")));
                    }
                } else if data + dsize > page {
                    return Err(bad(format!("record {i}: {dsize} bytes of data run past the page")));
                } else if nflags & F_SUBDATA != 0 {
                    if dsize != 48 {
                        return Err(bad(format!("record {i}: a named database of {dsize} bytes, expected 48")));
                    }
                    let d = &b[data as usize..data as usize + 48];
                    if u16at(d, 4) != 0 {
                        return Err(bad(format!("record {i}: a named database with flags {:#x}, an essg cache uses none", u16at(d, 4))));
                    }
                    trees.push(Tree { root: u64at(d, 40), depth: u16at(d, 6), main: false });
                }
            }
        }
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
