//! `essg-eval plot`: each figure is a well-formed SVG with the elements it should hold, made
//! from synthetic run folders and a tiny procedural cache; the CI arithmetic against known
//! values.

use essg_eval::runs::{aggregate, Metrics, Run};
use essg_eval::stats::{mean_ci95, t975};
use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// Parses an SVG and counts its elements by tag; `coloured` counts only those whose stroke
/// or fill is neither black nor white (the series, not the axes and the frame).
struct Svg {
    text: String,
}

impl Svg {
    fn load(p: &Path) -> Svg {
        let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{} is not well-formed XML: {e}", p.display()));
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        Svg { text }
    }
    fn count(&self, tag: &str, coloured: bool) -> usize {
        let doc = roxmltree::Document::parse(&self.text).unwrap();
        doc.descendants()
            .filter(|n| n.tag_name().name() == tag)
            .filter(|n| {
                if !coloured {
                    return true;
                }
                let c = n.attribute("stroke").filter(|s| *s != "none").or(n.attribute("fill")).unwrap_or("none").to_ascii_uppercase();
                !matches!(c.as_str(), "#000000" | "#FFFFFF" | "NONE" | "BLACK" | "WHITE")
            })
            .count()
    }
}

const NAMES: &str = "Rollout/score,Rollout/return,Rollout/move_success,Eval/node_recall,Eval/return";

/// A run folder: `blocks` rows, held-out evaluations every `eval_every` blocks (in the CSV
/// and in eval.jsonl) plus a final evaluation at block `blocks` (only in eval.jsonl).
fn write_run(dir: &Path, blocks: u64, eval_every: u64, offset: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = format!("block,env_steps,{NAMES}\n");
    let mut jsonl = String::new();
    let row = |b: u64, label: &str| {
        serde_json::json!({"block": b, "row": {
            "label": label, "episodes": 10, "node_recall": 0.1 + 0.05 * b as f64 + offset, "node_recall_std": 0.1,
            "episodic_return": 0.2 + 0.1 * b as f64 + offset, "episode_length": 20.0 + b as f64, "move_success_rate": 0.5,
            "path_length": 1.0 + 0.5 * b as f64 + offset, "edge_recall": 0.2, "stop_rate": 0.5}})
    };
    for b in 0..blocks {
        let ev = b % eval_every == 0;
        let (nr, ret) = (0.1 + 0.05 * b as f64 + offset, 0.2 + 0.1 * b as f64 + offset);
        let cell = |v: f64| if ev { format!("{v}") } else { String::new() };
        csv.push_str(&format!(
            "{b},{},{},{},{},{},{}\n",
            100 * (b + 1),
            0.2 + offset,
            0.3,
            0.6 + 0.01 * b as f64 + offset,
            cell(nr),
            cell(ret)
        ));
        if ev {
            jsonl.push_str(&format!("{}\n", row(b, &format!("block {b}"))));
        }
    }
    jsonl.push_str(&format!("{}\n", row(blocks, "final")));
    std::fs::write(dir.join("metrics.csv"), csv).unwrap();
    std::fs::write(dir.join("eval.jsonl"), jsonl).unwrap();
    std::fs::write(dir.join("config.toml"), "preset = \"small\"\n").unwrap();
}

#[test]
fn t_quantiles_and_intervals() {
    assert!(close(t975(1), 12.706205, 1e-6));
    assert!(close(t975(2), 4.302653, 1e-6));
    assert!(close(t975(30), 2.042272, 1e-6));
    // Beyond the table: the expansion against tabulated values.
    for (df, t) in [(31, 2.039513), (40, 2.021075), (60, 2.000298), (120, 1.979930), (1000, 1.962339)] {
        assert!(close(t975(df), t, 2e-4), "t975({df}) = {} vs {t}", t975(df));
    }
    // 1, 2, 3: mean 2, sample std 1, half-width t(0.975, 2) / sqrt(3).
    let c = mean_ci95(&[1.0, 2.0, 3.0]).unwrap();
    assert_eq!((c.n, c.mean, c.std), (3, 2.0, 1.0));
    let h = 4.302653 / 3f64.sqrt();
    assert!(close(c.lo, 2.0 - h, 1e-9) && close(c.hi, 2.0 + h, 1e-9));
    // NaN cells are skipped; one value has a zero-width interval; none gives None.
    let c = mean_ci95(&[f64::NAN, 0.5]).unwrap();
    assert_eq!((c.n, c.mean, c.lo, c.hi), (1, 0.5, 0.5, 0.5));
    assert!(mean_ci95(&[f64::NAN]).is_none());
    // Two seeds 0.2 and 0.4: mean 0.3, s = 0.141421, half-width 12.706205 * 0.1.
    let c = mean_ci95(&[0.2, 0.4]).unwrap();
    assert!(close(c.hi - c.mean, 1.2706205, 1e-6));
}

#[test]
fn runs_parse_and_aggregate() {
    let m = Metrics::parse("block,env_steps,a,b\n0,10,1.5,\n1,20,,2\n", "t").unwrap();
    assert_eq!(m.series("a").unwrap(), vec![(0, 1.5)]);
    assert_eq!(m.series("b").unwrap(), vec![(1, 2.0)]);
    assert!(m.series("c").is_none());
    assert!(Metrics::parse("step,a\n", "t").is_err());
    assert!(Metrics::parse("block,env_steps,a\n0,1\n", "t").is_err());

    let d = tempfile::tempdir().unwrap();
    write_run(&d.path().join("r"), 5, 2, 0.0);
    let r = Run::load(&d.path().join("r")).unwrap();
    // Evaluated at 0, 2, 4 in the CSV, and the final evaluation at 5 from eval.jsonl.
    let s = r.series("Eval/node_recall");
    assert_eq!(s.iter().map(|p| p.0).collect::<Vec<_>>(), vec![0, 2, 4, 5]);
    assert!(close(s[3].1, 0.35, 1e-12));
    assert_eq!(r.series("Rollout/move_success").len(), 5);
    assert_eq!(r.final_row().unwrap().0, 5);

    // Blocks that only some seeds reach average over those seeds.
    let a = aggregate(&[vec![(0, 1.0), (1, 2.0)], vec![(0, 3.0)]]);
    assert_eq!(a.len(), 2);
    assert_eq!((a[0].0, a[0].1.n, a[0].1.mean), (0, 2, 2.0));
    assert_eq!((a[1].0, a[1].1.n, a[1].1.mean), (1, 1, 2.0));
}

#[test]
fn curves_svg_has_a_band_and_line_per_label_and_panel() {
    let d = tempfile::tempdir().unwrap();
    let seeds: Vec<PathBuf> = (0..3).map(|i| d.path().join(format!("a-seed{i}"))).collect();
    for (i, s) in seeds.iter().enumerate() {
        write_run(s, 6, 2, 0.02 * i as f64);
    }
    let single = d.path().join("b-seed0");
    write_run(&single, 4, 2, 0.1);
    let out = d.path().join("figs/curves.svg");
    let st = bin()
        .args(["plot", "curves", "--runs"])
        .args(&seeds)
        .args(["--label", "A", "--runs"])
        .arg(&single)
        .args(["--label", "B", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let svg = Svg::load(&out);
    // Three panels; label A (3 seeds) has a CI band in each, label B (1 seed) none.
    assert_eq!(svg.count("polygon", true), 3);
    // A mean line per label and panel, plus the two legend entries of the first panel.
    assert_eq!(svg.count("polyline", true), 3 * 2 + 2);
    // Points: A has eval points at 0, 2, 4, 6 (final), B at 0, 2, 4 (final), in each of
    // the two held-out panels; move success every block: 6 + 4.
    assert_eq!(svg.count("circle", true), 2 * (4 + 3) + (6 + 4));
    assert!(svg.text.contains("A (n=3)") && svg.text.contains("B (n=1)"));
    assert!(svg.text.contains("Node Recall (held-out)"));

    // Mismatched labels and unknown metrics are refused.
    let bad =
        bin().args(["plot", "curves", "--runs"]).arg(&single).args(["--label", "x", "--label", "y", "--out"]).arg(&out).output().unwrap();
    assert!(!bad.status.success());
    let bad = bin().args(["plot", "curves", "--metrics", "Nope/x", "--runs"]).arg(&single).args(["--out"]).arg(&out).output().unwrap();
    assert!(!bad.status.success());
}

#[test]
fn paths_svg_has_a_labelled_point_per_run_and_row() {
    let d = tempfile::tempdir().unwrap();
    let runs: Vec<PathBuf> = (0..2).map(|i| d.path().join(format!("ppo-seed{i}"))).collect();
    for (i, r) in runs.iter().enumerate() {
        write_run(r, 4, 2, 0.05 * i as f64);
    }
    let rows = d.path().join("ref.json");
    std::fs::write(
        &rows,
        serde_json::json!({"rows": [{"label": "random (mh)", "episodes": 5, "node_recall": 0.2, "node_recall_std": 0.1, "episodic_return": 0.1,
            "episode_length": 8.0, "move_success_rate": 0.4, "path_length": 0.7, "edge_recall": 0.1, "stop_rate": 1.0}]})
        .to_string(),
    )
    .unwrap();
    let out = d.path().join("paths.svg");
    let st = bin()
        .args(["plot", "paths", "--runs"])
        .args(&runs)
        .args(["--label", "PPO", "--rows"])
        .arg(&rows)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let svg = Svg::load(&out);
    // Two panels of 3 points each, and a legend circle per group (PPO, random).
    assert_eq!(svg.count("circle", true), 2 * 3 + 2);
    for t in ["ppo-seed0", "ppo-seed1", "random (mh)", "Path Length vs Node Recall", "Path Length vs Episode Length"] {
        assert!(svg.text.contains(t), "{t} missing");
    }
    // Nothing to plot is an error.
    assert!(!bin().args(["plot", "paths", "--out"]).arg(&out).output().unwrap().status.success());
}

#[test]
fn trajectories_svg_draws_paths_headings_and_objects() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 8;
    let scenes = essg_sim::sources::procedural(&ProcgenConfig::default(), 3, 0);
    build_cache(&cache, &scenes, &params, &|_| {}).unwrap();
    for policy in ["oracle", "random"] {
        let out = d.path().join(format!("traj-{policy}.svg"));
        let st = bin()
            .args(["plot", "trajectories", "--cache"])
            .arg(&cache)
            .args(["--scene", "Proc0001", "--policy", policy, "--episodes", "2", "--seed", "5", "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(st.success());
        let svg = Svg::load(&out);
        // The same episodes through the library: a path per episode, a heading triangle
        // per pose (start included), a start ring per episode.
        let (world, c, _) =
            essg_eval::WorldArgs { cache: Some(cache.clone()), procgen: 0, heldout: Some("Proc0001".into()), ..Default::default() }
                .open()
                .unwrap();
        let s = world.scene_index("Proc0001").unwrap();
        let trajs = essg_eval::traj::reference(&world, s, policy, 4, 2, 5, Default::default()).unwrap();
        let poses: usize = trajs.iter().map(|t| t.poses.len()).sum();
        assert_eq!(svg.count("polyline", true), 2);
        assert_eq!(svg.count("polygon", true), poses);
        assert_eq!(svg.count("circle", true), 2);
        for t in &trajs {
            assert_eq!(t.poses.len(), t.stats.length as usize + 1);
            assert_eq!(t.objects.len(), c.scenes[s].record.scene.objects.len());
            assert!(svg.text.contains(&format!("length {}", t.stats.length)));
        }
        // Free space and the object boxes are rectangles (many of them).
        assert!(svg.count("rect", false) > c.scenes[s].record.scene.objects.len());
        assert!(svg.text.contains("Proc0001"));
    }
    // The oracle discovers objects: some box is drawn green.
    let svg = Svg::load(&d.path().join("traj-oracle.svg"));
    assert!(svg.text.to_ascii_uppercase().contains("#2CA02C"));
    // An unknown scene or policy is refused.
    let out = d.path().join("x.svg");
    assert!(!bin()
        .args(["plot", "trajectories", "--cache"])
        .arg(&cache)
        .args(["--scene", "Nope", "--out"])
        .arg(&out)
        .output()
        .unwrap()
        .status
        .success());
    assert!(!bin()
        .args(["plot", "trajectories", "--cache"])
        .arg(&cache)
        .args(["--policy", "greedy", "--out"])
        .arg(&out)
        .output()
        .unwrap()
        .status
        .success());
}

#[test]
fn curves_against_block_time_put_each_point_at_the_seconds_before_it() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("timed");
    std::fs::create_dir_all(&run).unwrap();
    // 5 blocks of 10 s; held-out evaluations before blocks 0, 2 and 4.
    let mut csv = String::from("block,env_steps,Block/seconds,Eval/node_recall\n");
    for b in 0..5u64 {
        let ev = if b % 2 == 0 { format!("{}", 0.5 + 0.1 * b as f64) } else { String::new() };
        csv.push_str(&format!("{b},{},10,{ev}\n", 100 * (b + 1)));
    }
    std::fs::write(run.join("metrics.csv"), csv).unwrap();
    let runs = [essg_eval::runs::Run::load(&run).unwrap()];
    assert_eq!(runs[0].seconds_before(0), 0.0);
    assert_eq!(runs[0].seconds_before(4), 40.0);
    let out = d.path().join("t.svg");
    let st = bin()
        .args(["plot", "curves", "--metrics", "Eval/node_recall", "--x", "seconds", "--runs"])
        .arg(&run)
        .args(["--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let svg = Svg::load(&out);
    assert!(svg.text.contains("block time (s)"));
    assert_eq!(svg.count("circle", true), 3);
    assert!(!bin()
        .args(["plot", "curves", "--x", "weeks", "--runs"])
        .arg(&run)
        .args(["--out"])
        .arg(&out)
        .output()
        .unwrap()
        .status
        .success());
}

/// `plot trials`: one circle per trial with an objective (and one per state in the legend),
/// the best-so-far line; a file that is not a study's trials.csv is refused by name.
#[test]
fn trials_figure_has_a_point_per_scored_trial() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("trials.csv");
    std::fs::write(&csv, "trial,state,objective,blocks,heldout_node_recall,seconds,ppo.lr\n0,complete,0.41,10,0.7,3.0,0.0001\n1,pruned,0.2,4,,1.0,0.0005\n2,complete,0.55,10,0.8,3.0,0.00001\n3,failed,,0,,0.5,0.0001\n4,complete,0.5,10,0.75,3.0,0.0001\n").unwrap();
    let out = dir.path().join("trials.svg");
    let st = bin().args(["plot", "trials", "--csv", csv.to_str().unwrap(), "--out", out.to_str().unwrap()]).status().unwrap();
    assert!(st.success());
    let svg = Svg::load(&out);
    // Four scored trials and two legend markers (complete, pruned).
    assert_eq!(svg.count("circle", true), 6, "{}", svg.text);
    assert!(svg.count("polyline", false) >= 1, "the best-so-far line");
    std::fs::write(&csv, "block,env_steps\n0,1\n").unwrap();
    let o = bin().args(["plot", "trials", "--csv", csv.to_str().unwrap(), "--out", out.to_str().unwrap()]).output().unwrap();
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not a trials.csv"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
