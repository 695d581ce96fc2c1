//! The module layers of essg-sim (issue 36, part 6): the env core (scenes, cache, kinematics,
//! visibility, scene graphs, reward, actions, the env, the evaluation loop and its metrics)
//! never refers to the layer on top of it (`plan::*`: the ego memory and features, the
//! frontier, the priors, coverage, the planners, the Stop rules, the expert; and `obs`, which
//! builds the policy's inputs from both), and no modules refer to each other in a circle.
//!
//! Read from the source: every `crate::a::b` path of a file (`use` lists included, `super::x`
//! of a sibling module too), comments, string literals and test modules (`#[cfg(test)] mod x
//! { ... }`: a test may drive its module with any layer) left out. A module is its file
//! (`cache/*` is one module, `cache`; each `plan/x.rs` is `plan::x`). A new module must be
//! given its layer here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The env core: what stepping an `Env` needs, and the data it is built from.
const CORE: &[&str] = &[
    "actions",
    "cache",
    "durable",
    "camera",
    "ego_config",
    "env",
    "error",
    "eval",
    "freespace",
    "geom",
    "graph",
    "kinematics",
    "labels",
    "netconfig",
    "procgen",
    "relations",
    "render",
    "reward",
    "scene",
    "sensors",
    "sources",
    "stagnation",
    "stats",
    "test_world",
    "visibility",
    "vocab",
];

/// On top of the core: the planners' tree and the observations.
fn is_upper(unit: &str) -> bool {
    unit == "plan" || unit.starts_with("plan::") || unit == "obs"
}

/// The source without comments and test modules, string and char literals emptied.
fn strip(src: &str) -> String {
    let code = strip_literals(src);
    // `#[cfg(test)]`, then `mod name {` and its block, balanced.
    let mut out = String::with_capacity(code.len());
    let mut rest = code.as_str();
    while let Some(k) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..k]);
        let after = &rest[k + "#[cfg(test)]".len()..];
        let t = after.trim_start();
        let is_block = t.starts_with("mod ") && t.find('{').is_some_and(|b| t.find(';').is_none_or(|c| b < c));
        if !is_block {
            out.push_str("#[cfg(test)]");
            rest = after;
            continue;
        }
        let open = after.len() - t.len() + t.find('{').unwrap();
        let mut depth = 0usize;
        let mut end = after.len();
        for (i, c) in after[open..].char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = open + i + 1;
                        break;
                    }
                }
                _ => {}
            }
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// The source without comments, with string and char literals emptied.
fn strip_literals(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            '/' if b.get(i + 1) == Some(&'/') => {
                while i < b.len() && b[i] != '\n' {
                    i += 1;
                }
            }
            '/' if b.get(i + 1) == Some(&'*') => {
                i += 2;
                while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                    i += 1;
                }
                i += 2;
            }
            '"' => {
                i += 1;
                while i < b.len() && b[i] != '"' {
                    i += if b[i] == '\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            // A char literal ('x', '\n', '"'); a lifetime ('a) is kept.
            '\'' if b.get(i + 2) == Some(&'\'') || b.get(i + 1) == Some(&'\\') => {
                i += 1;
                while i < b.len() && b[i] != '\'' {
                    i += if b[i] == '\\' { 2 } else { 1 };
                }
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    out
}

/// The paths a `use` group or a path starting at `s` names, each as its segments after the
/// prefix: `a::b`, `{a, b::{c, d}}`, `a::{self, b}`.
fn paths(s: &[char], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
    let skip_ws = |i: &mut usize| {
        while *i < s.len() && s[*i].is_whitespace() {
            *i += 1;
        }
    };
    skip_ws(i);
    if *i < s.len() && s[*i] == '{' {
        *i += 1;
        loop {
            skip_ws(i);
            if *i >= s.len() {
                return;
            }
            if s[*i] == '}' {
                *i += 1;
                return;
            }
            if s[*i] == ',' {
                *i += 1;
                continue;
            }
            let before = *i;
            paths(s, i, prefix, out);
            if *i == before {
                *i += 1;
            }
        }
    }
    let mut segs = prefix.to_vec();
    loop {
        let start = *i;
        while *i < s.len() && (s[*i].is_alphanumeric() || s[*i] == '_') {
            *i += 1;
        }
        if *i == start {
            break;
        }
        segs.push(s[start..*i].iter().collect());
        if *i + 1 < s.len() && s[*i] == ':' && s[*i + 1] == ':' {
            *i += 2;
            if *i < s.len() && s[*i] == '{' {
                paths(s, i, &segs, out);
                return;
            }
        } else {
            break;
        }
    }
    if segs.len() > prefix.len() {
        out.push(segs);
    }
}

/// The module (unit) a file's path names: `plan/x.rs` is `plan::x`, `plan/mod.rs` `plan`,
/// `cache/build.rs` `cache`; `None` for the crate root.
fn unit_of(file: &str) -> Option<String> {
    let p: Vec<&str> = file.trim_end_matches(".rs").split('/').filter(|s| *s != "mod").collect();
    match p.as_slice() {
        ["lib"] => None,
        ["plan", x, ..] => Some(format!("plan::{x}")),
        [m, ..] => Some(m.to_string()),
        [] => None,
    }
}

/// The unit a path of segments after `crate::` refers to, among `units`.
fn unit_named(segs: &[String], units: &BTreeSet<String>) -> Option<String> {
    let first = segs.first()?;
    if first == "plan" {
        if let Some(second) = segs.get(1) {
            let u = format!("plan::{second}");
            if units.contains(&u) {
                return Some(u);
            }
        }
        return units.contains("plan").then(|| "plan".to_string());
    }
    units.contains(first.as_str()).then(|| first.clone())
}

/// Per unit, the other units its files refer to: `files` are (path relative to `src`, source).
fn graph(files: &[(String, String)]) -> BTreeMap<String, BTreeSet<String>> {
    let units: BTreeSet<String> = files.iter().filter_map(|(f, _)| unit_of(f)).collect();
    let mut g: BTreeMap<String, BTreeSet<String>> = units.iter().map(|u| (u.clone(), BTreeSet::new())).collect();
    for (file, src) in files {
        let Some(unit) = unit_of(file) else { continue };
        // The module the file is: its `super::` is the parent of that.
        let module: Vec<String> = file.trim_end_matches(".rs").split('/').filter(|s| *s != "mod").map(String::from).collect();
        let parent = &module[..module.len() - 1];
        let s: Vec<char> = strip(src).chars().collect();
        let mut found = Vec::new();
        for (k, w) in s.windows(7).enumerate() {
            let at_word = k == 0 || !(s[k - 1].is_alphanumeric() || s[k - 1] == '_' || s[k - 1] == ':');
            if !at_word {
                continue;
            }
            let word: String = w.iter().collect();
            let (prefix, len) = if word == "crate::" {
                (Vec::new(), 7)
            } else if word == "super::" {
                (parent.to_vec(), 7)
            } else {
                continue;
            };
            let mut i = k + len;
            paths(&s, &mut i, &prefix, &mut found);
        }
        for p in found {
            if let Some(u) = unit_named(&p, &units).filter(|u| *u != unit) {
                g.get_mut(&unit).expect("a unit").insert(u);
            }
        }
    }
    g
}

/// The cycles of `g`: for each strongly connected component of more than one unit, one
/// circle through it, as `a -> b -> ... -> a`.
fn cycles(g: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    // Tarjan's strongly connected components.
    struct T<'a> {
        g: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        comps: Vec<Vec<&'a str>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        for w in &t.g[v] {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            loop {
                let w = t.stack.pop().unwrap();
                t.on.remove(w);
                comp.push(w);
                if w == v {
                    break;
                }
            }
            t.comps.push(comp);
        }
    }
    let mut t = T { g, index: BTreeMap::new(), low: BTreeMap::new(), stack: Vec::new(), on: BTreeSet::new(), comps: Vec::new() };
    for v in g.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    let mut out = Vec::new();
    for comp in t.comps.iter().filter(|c| c.len() > 1) {
        let inside: BTreeSet<&str> = comp.iter().copied().collect();
        let start = *inside.iter().next().unwrap();
        // The shortest way back to `start` inside the component (breadth first).
        let mut prev: BTreeMap<&str, &str> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([start]);
        let mut end = None;
        while let Some(v) = queue.pop_front() {
            for w in g[v].iter().map(String::as_str).filter(|w| inside.contains(w)) {
                if w == start {
                    end = Some(v);
                    break;
                }
                if !prev.contains_key(w) {
                    prev.insert(w, v);
                    queue.push_back(w);
                }
            }
            if end.is_some() {
                break;
            }
        }
        let mut path = vec![start];
        let mut v = end.unwrap();
        while v != start {
            path.push(v);
            v = prev[v];
        }
        path.push(start);
        let last = path.len() - 1;
        path[1..last].reverse();
        out.push(path.join(" -> "));
    }
    out
}

/// Every `.rs` file under `dir`, as (path relative to `root`, source).
fn sources(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(root, &p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/");
            out.push((rel, std::fs::read_to_string(&p).unwrap()));
        }
    }
}

#[test]
fn the_env_core_never_refers_to_the_planners_and_no_modules_form_a_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&root, &root, &mut files);
    let g = graph(&files);
    let unplaced: Vec<&String> = g.keys().filter(|u| !CORE.contains(&u.as_str()) && !is_upper(u)).collect();
    assert!(unplaced.is_empty(), "modules without a layer (add them to CORE or the plan tree): {unplaced:?}");
    let mut wrong = Vec::new();
    for (u, refs) in &g {
        if CORE.contains(&u.as_str()) {
            wrong.extend(refs.iter().filter(|r| is_upper(r)).map(|r| format!("core module {u} refers to {r}")));
        }
    }
    let circles = cycles(&g);
    for line in wrong.iter().chain(&circles) {
        eprintln!("{line}");
    }
    assert!(wrong.is_empty(), "the env core refers to the layer on top of it:\n{}", wrong.join("\n"));
    assert!(circles.is_empty(), "modules that refer to each other in a circle:\n{}", circles.join("\n"));
    // The check reads what it should: the planners refer to the env, the env to the cache.
    assert!(g["plan::policy"].contains("env") && g["env"].contains("cache"), "{g:?}");
}

/// The reading itself: `use` groups, nested paths, `super::` of a sibling, comments, strings
/// and test modules, and a circle found and named.
#[test]
fn the_layer_check_reads_paths_and_finds_a_circle() {
    let files: Vec<(String, String)> = [
        ("lib.rs", "pub mod env; pub mod plan;"),
        ("env.rs", "use crate::{graph, plan::{ego::Memory, frontier}};\n// crate::obs in a comment\nlet s = \"crate::obs\";"),
        ("graph.rs", "fn f() -> crate::error::E { todo!() }"),
        ("error.rs", ""),
        ("plan/mod.rs", "pub mod ego; pub mod frontier;"),
        ("plan/ego.rs", "use super::frontier::Shown;"),
        ("plan/frontier.rs", "use crate::env::EnvScene; mod inner { use super::*; }\n#[cfg(test)]\nmod tests { use crate::obs::X; }"),
        ("obs.rs", ""),
    ]
    .iter()
    .map(|(f, s)| (f.to_string(), s.to_string()))
    .collect();
    let g = graph(&files);
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<String>>();
    assert_eq!(g["env"], set(&["graph", "plan::ego", "plan::frontier"]));
    assert_eq!(g["graph"], set(&["error"]));
    assert_eq!(g["plan::ego"], set(&["plan::frontier"]));
    assert_eq!(g["plan::frontier"], set(&["env"]));
    assert!(g["obs"].is_empty());
    assert_eq!(cycles(&g), vec!["env -> plan::frontier -> env".to_string()]);
}
