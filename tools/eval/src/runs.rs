//! Reading the run folders that essg-learner writes: `metrics.csv` (header
//! `block,env_steps,<names>`, one row per block, empty cells NaN) and `eval.jsonl` (one
//! `{"block": n, "row": TableRow}` per held-out evaluation, the final one included).

use crate::stats::{mean_ci95, MeanCi};
use anyhow::{bail, Context, Result};
use essg_sim::eval::TableRow;
use std::collections::BTreeMap;
use std::path::Path;

/// The scalar columns of a `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    /// Column names after `block` and `env_steps`.
    pub names: Vec<String>,
    pub blocks: Vec<u64>,
    pub env_steps: Vec<u64>,
    /// One row per block, `names.len()` values (NaN where the cell is empty).
    pub rows: Vec<Vec<f64>>,
}

impl Metrics {
    pub fn parse(text: &str, what: &str) -> Result<Metrics> {
        let mut lines = text.lines().enumerate();
        let header = lines.next().map(|(_, l)| l).unwrap_or("");
        let cols: Vec<&str> = header.split(',').collect();
        if cols.len() < 2 || cols[0] != "block" || cols[1] != "env_steps" {
            bail!("{what}: header {header:?} does not start with block,env_steps");
        }
        let names: Vec<String> = cols[2..].iter().map(|s| s.to_string()).collect();
        let mut m = Metrics { names, blocks: Vec::new(), env_steps: Vec::new(), rows: Vec::new() };
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != cols.len() {
                bail!("{what}: line {}: {} fields, the header has {}", i + 1, cells.len(), cols.len());
            }
            let int =
                |s: &str, k: &str| s.trim().parse::<u64>().with_context(|| format!("{what}: line {}: {k} {s:?} is not an integer", i + 1));
            m.blocks.push(int(cells[0], "block")?);
            m.env_steps.push(int(cells[1], "env_steps")?);
            let vals = cells[2..]
                .iter()
                .map(|c| {
                    let c = c.trim();
                    if c.is_empty() {
                        Ok(f64::NAN)
                    } else {
                        c.parse::<f64>().with_context(|| format!("{what}: line {}: {c:?} is not a number", i + 1))
                    }
                })
                .collect::<Result<Vec<f64>>>()?;
            m.rows.push(vals);
        }
        Ok(m)
    }

    pub fn load(path: &Path) -> Result<Metrics> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Metrics::parse(&text, &path.display().to_string())
    }

    /// The (block, value) points of a column where it is not NaN.
    pub fn series(&self, name: &str) -> Option<Vec<(u64, f64)>> {
        let k = self.names.iter().position(|n| n == name)?;
        Some(self.blocks.iter().zip(&self.rows).filter(|(_, r)| r[k].is_finite()).map(|(&b, r)| (b, r[k])).collect())
    }
}

/// The held-out evaluations of `eval.jsonl`, in file order.
pub fn load_evals(path: &Path) -> Result<Vec<(u64, TableRow)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        #[derive(serde::Deserialize)]
        struct Line {
            block: u64,
            row: TableRow,
        }
        let l: Line = serde_json::from_str(line).with_context(|| format!("{}: line {}", path.display(), i + 1))?;
        out.push((l.block, l.row));
    }
    Ok(out)
}

/// One run folder: its metrics and, when present, its held-out evaluations.
#[derive(Clone, Debug)]
pub struct Run {
    pub dir: std::path::PathBuf,
    pub metrics: Metrics,
    pub evals: Vec<(u64, TableRow)>,
}

/// The held-out metrics a curve can show, with the `eval.jsonl` column they come from.
pub const EVAL_COLUMNS: &[(&str, fn(&TableRow) -> f64)] = &[
    ("Eval/node_recall", |r| r.node_recall),
    ("Eval/return", |r| r.episodic_return),
    ("Eval/episode_length", |r| r.episode_length),
    ("Eval/move_success", |r| r.move_success_rate),
    ("Eval/path_length", |r| r.path_length),
];

impl Run {
    pub fn load(dir: &Path) -> Result<Run> {
        let metrics = Metrics::load(&dir.join("metrics.csv"))?;
        let ev = dir.join("eval.jsonl");
        let evals = if ev.exists() { load_evals(&ev)? } else { Vec::new() };
        Ok(Run { dir: dir.to_path_buf(), metrics, evals })
    }

    /// The points of a metric: the non-NaN cells of `metrics.csv`; for an `Eval/` column
    /// also the `eval.jsonl` evaluations at blocks the CSV has no value for (the learner's
    /// final evaluation after the last block is only there).
    pub fn series(&self, name: &str) -> Vec<(u64, f64)> {
        let mut pts: BTreeMap<u64, f64> = self.metrics.series(name).unwrap_or_default().into_iter().collect();
        if let Some((_, f)) = EVAL_COLUMNS.iter().find(|(n, _)| *n == name) {
            for (b, r) in &self.evals {
                let v = f(r);
                if v.is_finite() {
                    pts.entry(*b).or_insert(v);
                }
            }
        }
        pts.into_iter().collect()
    }

    /// Seconds of block time (the sum of `Block/seconds`) of the blocks before `block`: the
    /// clock of an evaluation made before that block trains.
    pub fn seconds_before(&self, block: u64) -> f64 {
        self.metrics.series("Block/seconds").unwrap_or_default().iter().filter(|(b, _)| *b < block).map(|(_, s)| s).sum()
    }

    /// The last held-out evaluation (the final table row of the run).
    pub fn final_row(&self) -> Option<&(u64, TableRow)> {
        self.evals.last()
    }
}

/// Mean and 95 % CI across seed runs at every block any of them has a value at (each block
/// over the runs that have it; `n` says how many).
pub fn aggregate(series: &[Vec<(u64, f64)>]) -> Vec<(u64, MeanCi)> {
    let mut by: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for s in series {
        for &(b, v) in s {
            by.entry(b).or_default().push(v);
        }
    }
    by.into_iter().filter_map(|(b, v)| mean_ci95(&v).map(|c| (b, c))).collect()
}
