//! Training metrics of one run: this module owns the run folder's `metrics.csv` and its
//! TensorBoard event files, and nothing else (the console line per block is the caller's).
//!
//! Layout of a run folder `RUN/`:
//! - `RUN/metrics.csv`: header `block,env_steps,<names...>`, one row per block, values as
//!   `{}` of f64 (NaN as an empty field). On resume from block `b`, rows with `block >= b`
//!   are dropped (atomic rewrite: `metrics.csv.tmp` + rename), then rows are appended.
//! - `RUN/events.out.tfevents.<unix secs>.<hostname>.<pid>.essg`: TFRecord-framed `Event`
//!   protos, directly in the run folder so `tensorboard --logdir runs/` shows one run per
//!   folder. The TensorBoard step is the *block* number. Each open (fresh or resumed) starts
//!   a new file whose first record carries `file_version = "brain.Event:2"`; a resumed file
//!   then writes `SessionLog{status: START}` at step `b`, which tells TensorBoard to purge
//!   the older files' points with step >= `b`.
//!
//! Both files are written through to the OS after every block (no fsync), so a killed
//! run loses at most the block being written.

use essg_sim::durable::{self, kill_point};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// An error of the metrics files; every variant names the file concerned.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// An I/O error on `path`.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    /// An existing CSV whose header differs from the one this run would write.
    #[error("{}: header {found:?} differs from expected {expected:?}", path.display())]
    HeaderMismatch { path: PathBuf, expected: String, found: String },
    /// A malformed CSV line (1-based line number).
    #[error("{}: line {line}: {msg}", path.display())]
    BadCsv { path: PathBuf, line: usize, msg: String },
    /// A scalar name that cannot be a CSV column (empty, duplicate, reserved, or with `,"\r\n`).
    #[error("{}: bad scalar name {name:?}: {msg}", path.display())]
    BadName { path: PathBuf, name: String, msg: &'static str },
    /// `write_block` got a different number of values than names.
    #[error("{}: {got} values given for {expected} names", path.display())]
    WrongValueCount { path: PathBuf, expected: usize, got: usize },
    /// `write_block` got a block below `min`: the last block written + 1, or the resume block.
    #[error("{}: block {block} is below {min} (blocks must increase)", path.display())]
    BlockOrder { path: PathBuf, block: u64, min: u64 },
    /// A fresh (non-resumed) open found metrics already there.
    #[error("{}: already holds metrics; pass resume_from_block to continue this run", path.display())]
    Exists { path: PathBuf },
    /// A truncated or corrupt TFRecord, or an undecodable Event, at a byte offset of the file.
    #[error("{}: record at byte offset {offset}: {msg}", path.display())]
    BadRecord { path: PathBuf, offset: u64, msg: String },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> MetricsError + '_ {
    move |source| MetricsError::Io { path: path.to_path_buf(), source }
}

/// Writes the CSV rows and TensorBoard scalars of one run.
#[derive(Debug)]
pub struct MetricsWriter {
    names: Vec<String>,
    csv_path: PathBuf,
    csv: File,
    events_path: PathBuf,
    events: File,
    /// The smallest block `write_block` accepts next.
    next_block: u64,
}

impl MetricsWriter {
    /// Creates or resumes the metrics of `run_dir` (created if missing); `names` are the
    /// scalar columns and TensorBoard tags, in order. With `resume_from_block = None` an
    /// existing non-empty `metrics.csv` is refused ([`MetricsError::Exists`]); with
    /// `Some(b)` its header must match and its rows with `block >= b` are dropped.
    pub fn open(run_dir: &Path, names: &[&str], resume_from_block: Option<u64>) -> Result<Self, MetricsError> {
        fs::create_dir_all(run_dir).map_err(io_err(run_dir))?;
        let csv_path = run_dir.join("metrics.csv");
        let mut seen: Vec<&str> = vec!["block", "env_steps"];
        for &n in names {
            let bad = |msg| Err(MetricsError::BadName { path: csv_path.clone(), name: n.into(), msg });
            if n.is_empty() || n.contains([',', '"', '\r', '\n']) {
                return bad("empty or contains one of , \" CR LF");
            }
            if seen.contains(&n) {
                return bad("duplicate or reserved");
            }
            seen.push(n);
        }
        let header = seen.join(",");
        let existing = match fs::read_to_string(&csv_path) {
            Ok(s) => s,
            Err(e) if e.kind() == io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(io_err(&csv_path)(e)),
        };
        if !existing.is_empty() {
            let Some(b) = resume_from_block else { return Err(MetricsError::Exists { path: csv_path }) };
            let found = existing.lines().next().unwrap_or("");
            if found != header {
                return Err(MetricsError::HeaderMismatch { path: csv_path, expected: header, found: found.into() });
            }
            let mut kept = format!("{header}\n");
            // A last line without '\n' is a row cut short by a kill: always dropped.
            for (i, line) in existing.split_inclusive('\n').enumerate().skip(1) {
                if !line.ends_with('\n') || line.trim().is_empty() {
                    continue;
                }
                let first = line.split(',').next().unwrap_or("").trim();
                let block: u64 = first.parse().map_err(|_| MetricsError::BadCsv {
                    path: csv_path.clone(),
                    line: i + 1,
                    msg: format!("block {first:?} is not an integer"),
                })?;
                if block < b {
                    kept.push_str(line);
                }
            }
            let tmp = run_dir.join("metrics.csv.tmp");
            let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
            f.write_all(kept.as_bytes()).and_then(|_| f.sync_all()).map_err(io_err(&tmp))?;
            kill_point("metrics/cut_written");
            fs::rename(&tmp, &csv_path).map_err(io_err(&csv_path))?;
            durable::sync_dir(run_dir).map_err(io_err(run_dir))?;
            kill_point("metrics/cut_renamed");
        } else {
            durable::write_synced(&csv_path, format!("{header}\n").as_bytes()).map_err(io_err(&csv_path))?;
            kill_point("metrics/created");
        }
        let csv = OpenOptions::new().append(true).open(&csv_path).map_err(io_err(&csv_path))?;

        let secs = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let name = format!("events.out.tfevents.{secs}.{}.{}.essg", hostname(), std::process::id());
        let events_path = run_dir.join(name);
        // Append: a reopen within the same second and process continues the same stream.
        let events = OpenOptions::new().create(true).append(true).open(&events_path).map_err(io_err(&events_path))?;
        let mut w = MetricsWriter {
            names: names.iter().map(|s| s.to_string()).collect(),
            csv_path,
            csv,
            events_path,
            events,
            next_block: resume_from_block.unwrap_or(0),
        };
        let (mut buf, mut ev) = (Vec::new(), Vec::new());
        put_f64(&mut ev, 1, wall_time());
        put_bytes(&mut ev, 3, b"brain.Event:2");
        frame_record(&mut buf, &ev);
        if let Some(b) = resume_from_block {
            ev.clear();
            put_f64(&mut ev, 1, wall_time());
            put_varint(&mut ev, 2 << 3);
            put_varint(&mut ev, b);
            put_bytes(&mut ev, 7, &[0x08, 0x01]); // session_log = 7: SessionLog{status: START}
            frame_record(&mut buf, &ev);
        }
        w.events.write_all(&buf).and_then(|_| w.events.flush()).map_err(io_err(&w.events_path))?;
        Ok(w)
    }

    /// Path of this run's `metrics.csv`.
    pub fn csv_path(&self) -> &Path {
        &self.csv_path
    }

    /// Path of the event file this writer appends to.
    pub fn events_path(&self) -> &Path {
        &self.events_path
    }

    /// Writes one block's scalars (`values` in the order of the names given to `open`) as a
    /// CSV row and one TensorBoard scalar per name at step `block`, then flushes both files.
    /// Blocks must increase strictly (and start at or after the resume block).
    pub fn write_block(&mut self, block: u64, env_steps: u64, values: &[f64]) -> Result<(), MetricsError> {
        if values.len() != self.names.len() {
            let (expected, got) = (self.names.len(), values.len());
            return Err(MetricsError::WrongValueCount { path: self.csv_path.clone(), expected, got });
        }
        if block < self.next_block {
            return Err(MetricsError::BlockOrder { path: self.csv_path.clone(), block, min: self.next_block });
        }
        let mut row = format!("{block},{env_steps}");
        for v in values {
            row.push(',');
            if !v.is_nan() {
                row.push_str(&v.to_string());
            }
        }
        row.push('\n');
        let mut buf = Vec::new();
        let now = wall_time();
        for (name, &v) in self.names.iter().zip(values) {
            frame_record(&mut buf, &encode_scalar_event(now, block as i64, name, v as f32));
        }
        // Synced: a checkpoint of this block may name it next.
        self.csv.write_all(row.as_bytes()).and_then(|_| self.csv.sync_data()).map_err(io_err(&self.csv_path))?;
        kill_point("metrics/row_written");
        self.events.write_all(&buf).and_then(|_| self.events.flush()).map_err(io_err(&self.events_path))?;
        self.next_block = block.saturating_add(1);
        Ok(())
    }
}

fn wall_time() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

fn hostname() -> String {
    let raw = fs::read_to_string("/proc/sys/kernel/hostname").or_else(|_| std::env::var("HOSTNAME"));
    let h = raw.unwrap_or_default().trim().replace(|c: char| !c.is_ascii_alphanumeric() && !"-_.".contains(c), "_");
    if h.is_empty() {
        "localhost".into()
    } else {
        h
    }
}

/// Reads a `metrics.csv`: its header fields and every row as f64 (block and env_steps
/// included; an empty field reads as NaN). Any malformed line is an error.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>), MetricsError> {
    let text = fs::read_to_string(path).map_err(io_err(path))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap_or("").split(',').map(String::from).collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let bad = |msg: String| MetricsError::BadCsv { path: path.to_path_buf(), line: i + 2, msg };
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            return Err(bad(format!("{} fields, header has {}", fields.len(), header.len())));
        }
        let row = fields
            .iter()
            .map(|f| match f.trim() {
                "" => Ok(f64::NAN),
                t => t.parse::<f64>().map_err(|_| bad(format!("{t:?} is not a number"))),
            })
            .collect::<Result<Vec<f64>, _>>()?;
        rows.push(row);
    }
    Ok((header, rows))
}

/// Reads one event file and returns `(step, tag, simple_value)` of every scalar in file
/// order (no purge across a resume's files), verifying both CRCs of every record. Events without scalars are skipped;
/// truncation, a CRC mismatch or an undecodable Event is [`MetricsError::BadRecord`].
pub fn read_events(path: &Path) -> Result<Vec<(i64, String, f32)>, MetricsError> {
    let data = fs::read(path).map_err(io_err(path))?;
    let mut out = Vec::new();
    let mut pos = 0usize;
    while pos < data.len() {
        let bad = |msg: &str| MetricsError::BadRecord { path: path.to_path_buf(), offset: pos as u64, msg: msg.into() };
        let rest = &data[pos..];
        if rest.len() < 12 {
            return Err(bad("truncated record header"));
        }
        if u32::from_le_bytes(rest[8..12].try_into().unwrap()) != masked_crc32c(&rest[..8]) {
            return Err(bad("length CRC mismatch"));
        }
        let len = u64::from_le_bytes(rest[..8].try_into().unwrap());
        let end = usize::try_from(len).ok().and_then(|l| l.checked_add(16)).filter(|&e| e <= rest.len());
        let Some(end) = end else { return Err(bad("truncated record data")) };
        let body = &rest[12..end - 4];
        if u32::from_le_bytes(rest[end - 4..end].try_into().unwrap()) != masked_crc32c(body) {
            return Err(bad("data CRC mismatch"));
        }
        decode_event(body, &mut out).map_err(|m| bad(&format!("bad Event: {m}")))?;
        pos += end;
    }
    Ok(out)
}

// ---- CRC-32C (Castagnoli, reflected polynomial 0x82F63B78) and the TFRecord mask ----

const CRC_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0x82F6_3B78 } else { c >> 1 };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

fn crc32c(data: &[u8]) -> u32 {
    !data.iter().fold(!0u32, |c, &b| CRC_TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8))
}

fn mask_crc(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn masked_crc32c(data: &[u8]) -> u32 {
    mask_crc(crc32c(data))
}

fn frame_record(out: &mut Vec<u8>, data: &[u8]) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
}

// ---- Protobuf: the few fields of Event / Summary / Summary.Value this module uses ----

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_f64(out: &mut Vec<u8>, field: u32, v: f64) {
    put_varint(out, (field as u64) << 3 | 1);
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    put_varint(out, (field as u64) << 3 | 2);
    put_varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

/// `Event{wall_time, step, summary: Summary{value: [Value{tag, simple_value}]}}`.
fn encode_scalar_event(wall_time: f64, step: i64, tag: &str, value: f32) -> Vec<u8> {
    let mut val = Vec::new();
    put_bytes(&mut val, 1, tag.as_bytes());
    put_varint(&mut val, 2 << 3 | 5);
    val.extend_from_slice(&value.to_le_bytes());
    let mut summary = Vec::new();
    put_bytes(&mut summary, 1, &val);
    let mut ev = Vec::new();
    put_f64(&mut ev, 1, wall_time);
    put_varint(&mut ev, 2 << 3);
    put_varint(&mut ev, step as u64);
    put_bytes(&mut ev, 5, &summary);
    ev
}

/// Raw value of one decoded field.
enum Field<'a> {
    Varint(u64),
    Fixed64,
    Fixed32([u8; 4]),
    Bytes(&'a [u8]),
}

/// Splits a message into `(field number, value)`; any truncation or group is an error.
fn fields(mut b: &[u8]) -> Result<Vec<(u64, Field<'_>)>, String> {
    fn varint(b: &mut &[u8]) -> Result<u64, String> {
        let mut v = 0u64;
        for i in 0..10 {
            let (&byte, rest) = b.split_first().ok_or("truncated varint")?;
            *b = rest;
            v |= ((byte & 0x7f) as u64) << (7 * i);
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint longer than 10 bytes".into())
    }
    fn take<'a>(b: &mut &'a [u8], n: u64) -> Result<&'a [u8], String> {
        let n = usize::try_from(n).ok().filter(|&n| n <= b.len()).ok_or("truncated field")?;
        let (head, rest) = b.split_at(n);
        *b = rest;
        Ok(head)
    }
    let mut out = Vec::new();
    while !b.is_empty() {
        let key = varint(&mut b)?;
        let f = match key & 7 {
            0 => Field::Varint(varint(&mut b)?),
            1 => take(&mut b, 8).map(|_| Field::Fixed64)?,
            2 => {
                let n = varint(&mut b)?;
                Field::Bytes(take(&mut b, n)?)
            }
            5 => Field::Fixed32(take(&mut b, 4)?.try_into().unwrap()),
            w => return Err(format!("unsupported wire type {w}")),
        };
        out.push((key >> 3, f));
    }
    Ok(out)
}

fn decode_event(b: &[u8], out: &mut Vec<(i64, String, f32)>) -> Result<(), String> {
    let (mut step, mut summaries) = (0i64, Vec::new());
    for (num, f) in fields(b)? {
        match (num, f) {
            (2, Field::Varint(v)) => step = v as i64,
            (5, Field::Bytes(s)) => summaries.push(s),
            _ => {}
        }
    }
    for s in summaries {
        for (num, f) in fields(s)? {
            let (1, Field::Bytes(v)) = (num, f) else { continue };
            let (mut tag, mut value) = (String::new(), None);
            for (n, f) in fields(v)? {
                match (n, f) {
                    (1, Field::Bytes(t)) => tag = String::from_utf8(t.to_vec()).map_err(|_| "tag is not UTF-8")?,
                    (2, Field::Fixed32(x)) => value = Some(f32::from_le_bytes(x)),
                    _ => {}
                }
            }
            if let Some(v) = value {
                out.push((step, tag, v));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAMES: [&str; 3] = ["Rollout/score", "Loss/policy", "curriculum/stage"];

    fn row(b: u64) -> Vec<f64> {
        vec![b as f64 * 0.1, -1.0 / (b as f64 + 3.0), b as f64]
    }

    fn write(dir: &Path, resume: Option<u64>, blocks: std::ops::Range<u64>) -> PathBuf {
        let mut w = MetricsWriter::open(dir, &NAMES, resume).unwrap();
        for b in blocks {
            w.write_block(b, b * 1000, &row(b)).unwrap();
        }
        w.events_path().to_path_buf()
    }

    #[test]
    fn crc32c_vectors_and_mask() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA); // RFC 3720 B.4
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
        assert_eq!(crc32c(&(0u8..32).collect::<Vec<_>>()), 0x46DD_794E);
        assert_eq!(mask_crc(0), 0xa282_ead8);
        // ((crc >> 15) | (crc << 17)) + 0xa282ead8, checked against TensorBoard's masked_crc32c.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn event_encoding_known_bytes() {
        let ev = encode_scalar_event(1.5, 3, "a/b", 0.5);
        let want: Vec<u8> = [
            &[0x09][..],
            &[0, 0, 0, 0, 0, 0, 0xf8, 0x3f], // wall_time = 1.5
            &[0x10, 0x03],                   // step = 3
            &[0x2a, 0x0c, 0x0a, 0x0a],       // summary{ value{ (len 12, 10)
            &[0x0a, 0x03, b'a', b'/', b'b'], // tag = "a/b"
            &[0x15, 0, 0, 0, 0x3f],          // simple_value = 0.5f
        ]
        .concat();
        assert_eq!(ev, want);
        let mut rec = Vec::new();
        frame_record(&mut rec, &ev);
        assert_eq!(&rec[..8], &25u64.to_le_bytes());
        assert_eq!(rec.len(), 8 + 4 + 25 + 4);
    }

    #[test]
    fn three_blocks_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let ev = write(dir.path(), None, 0..3);
        let name = ev.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with("events.out.tfevents.") && name.ends_with(".essg"));
        let (header, rows) = read_csv(&dir.path().join("metrics.csv")).unwrap();
        assert_eq!(header, ["block", "env_steps", NAMES[0], NAMES[1], NAMES[2]]);
        for (b, r) in rows.iter().enumerate() {
            let b = b as u64;
            assert_eq!(r, &[&[b as f64, (b * 1000) as f64][..], &row(b)].concat());
        }
        assert_eq!(rows.len(), 3);
        let want: Vec<(i64, String, f32)> =
            (0..3u64).flat_map(|b| NAMES.iter().zip(row(b)).map(move |(n, v)| (b as i64, n.to_string(), v as f32))).collect();
        assert_eq!(read_events(&ev).unwrap(), want);
    }

    #[test]
    fn resume_drops_later_blocks_and_checks_header() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), None, 0..4);
        let again = MetricsWriter::open(dir.path(), &NAMES, None).unwrap_err();
        assert!(matches!(again, MetricsError::Exists { .. }), "{again}");
        // A row cut short by a kill must not survive as block "1".
        OpenOptions::new().append(true).open(dir.path().join("metrics.csv")).unwrap().write_all(b"1").unwrap();
        let ev = write(dir.path(), Some(2), 2..5);
        let (_, rows) = read_csv(&dir.path().join("metrics.csv")).unwrap();
        let blocks: Vec<f64> = rows.iter().map(|r| r[0]).collect();
        assert_eq!(blocks, [0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(rows[3], [&[3.0, 3000.0][..], &row(3)].concat());
        assert!(!dir.path().join("metrics.csv.tmp").exists());
        assert!(read_events(&ev).unwrap().iter().any(|e| e.0 == 4));
        // Event{step: 2, session_log: SessionLog{status: START}}, so TensorBoard purges steps >= 2.
        assert!(fs::read(&ev).unwrap().windows(6).any(|w| w == [0x10, 2, 0x3a, 2, 8, 1]));
        let mut w = MetricsWriter::open(dir.path(), &NAMES, Some(5)).unwrap();
        assert!(matches!(w.write_block(4, 0, &row(4)), Err(MetricsError::BlockOrder { .. })));
        w.write_block(5, 5000, &row(5)).unwrap();
        assert!(matches!(w.write_block(5, 0, &row(5)), Err(MetricsError::BlockOrder { .. })));
        let err = w.write_block(6, 0, &[1.0]).unwrap_err();
        assert!(matches!(err, MetricsError::WrongValueCount { expected: 3, got: 1, .. }));
        let err = MetricsWriter::open(dir.path(), &["Rollout/score"], Some(2)).unwrap_err();
        assert!(matches!(err, MetricsError::HeaderMismatch { .. }));
        assert!(err.to_string().contains("metrics.csv"), "{err}");
        let err = MetricsWriter::open(dir.path(), &["a,b"], None).unwrap_err();
        assert!(matches!(err, MetricsError::BadName { .. }), "{err}");
    }

    #[test]
    fn corrupt_event_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let ev = write(dir.path(), None, 0..2);
        let good = fs::read(&ev).unwrap();
        let bad_path = dir.path().join("bad");
        let check = |bytes: &[u8], offset: u64, msg: &str| {
            fs::write(&bad_path, bytes).unwrap();
            let err = read_events(&bad_path).unwrap_err();
            let MetricsError::BadRecord { offset: o, .. } = &err else { panic!("{err}") };
            assert_eq!(*o, offset, "{err}");
            assert!(err.to_string().contains(msg) && err.to_string().contains("bad"), "{err}");
        };
        let mut starts = vec![0usize];
        while let Some(&s) = starts.last().filter(|&&s| s < good.len()) {
            starts.push(s + 16 + u64::from_le_bytes(good[s..s + 8].try_into().unwrap()) as usize);
        }
        assert_eq!(starts.pop(), Some(good.len()));
        let second = starts[1];
        check(&good[..good.len() - 3], *starts.last().unwrap() as u64, "truncated record data");
        check(&good[..second + 5], second as u64, "truncated record header");
        let mut flipped = good.clone();
        flipped[second + 12 + 3] ^= 0x40; // a data byte of the second record
        check(&flipped, second as u64, "data CRC mismatch");
        let mut flipped = good.clone();
        flipped[second] ^= 0x01; // its length
        check(&flipped, second as u64, "length CRC mismatch");
        for cut in 0..good.len() {
            fs::write(&bad_path, &good[..cut]).unwrap();
            assert_eq!(read_events(&bad_path).is_ok(), starts.contains(&cut)); // and no panic
        }
    }

    #[test]
    fn nan_is_an_empty_field() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = MetricsWriter::open(dir.path(), &NAMES, None).unwrap();
        w.write_block(7, 70, &[f64::NAN, 2.5, f64::INFINITY]).unwrap();
        let text = fs::read_to_string(w.csv_path()).unwrap();
        assert_eq!(text.lines().nth(1), Some("7,70,,2.5,inf"));
        let (_, rows) = read_csv(w.csv_path()).unwrap();
        assert!(rows[0][2].is_nan() && rows[0][3] == 2.5 && rows[0][4] == f64::INFINITY);
        let ev = read_events(w.events_path()).unwrap();
        assert!(ev[0].2.is_nan() && ev[1].2 == 2.5 && ev[2].2 == f32::INFINITY);
    }
}
