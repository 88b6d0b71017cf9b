//! Rules on the shape of `rims-core`'s source, checked on every `cargo test`
//! (docs/architecture.md says why):
//!
//! * speed tricks — `#[inline(always)]`, `#[target_feature]`, `core::arch`/`std::arch` and
//!   `unsafe` — appear only in the lanes module and the two run-time dispatch points (the
//!   filter kernels and the live drain);
//! * the `use crate::…` imports between the crate's files form no circle;
//! * no `nav` file holds more than 700 lines of non-test code.
//!
//! Each rule is also run on a planted violation, which it must catch.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Files where the speed tricks are allowed (paths relative to `src/`).
const TRICKS_ALLOWED: [&str; 4] = [
    "dsp/lanes.rs",
    "filter/retune.rs",
    "filter/retune/block.rs",
    "nav/live/mod.rs",
];

/// Per-epoch stage functions the live drain's AVX2 copy must inline to compile them for
/// AVX2 (`nav/live/mod.rs`, `LivePipeline::drain_one`): `#[inline(always)]` is allowed on
/// these and nothing else outside [`TRICKS_ALLOWED`]. The last four are helpers that LLVM
/// would leave out of line there (it takes their call sites for cold): each inlined saves
/// 1–2.3 % of the drain's instructions and more of its time (docs/architecture.md).
const DRAIN_INLINED: [(&str, &str); 31] = [
    ("nav/time_align.rs", "bracket_imu"),
    ("nav/time_align.rs", "interp_rotated"),
    ("nav/platform.rs", "sin_cos2"),
    ("nav/time_align.rs", "push_imu_ready"),
    ("nav/time_align.rs", "push_platforms_ready"),
    ("nav/time_align.rs", "push_encoder_ready"),
    ("nav/time_align.rs", "pop_ready"),
    ("nav/time_align.rs", "release"),
    ("nav/frontend.rs", "process_into"),
    ("nav/platform.rs", "update"),
    ("nav/platform.rs", "extrapolate"),
    ("nav/rotation_removal.rs", "retune"),
    ("nav/rotation_removal.rs", "filter"),
    ("nav/zupt.rs", "push"),
    ("nav/inertial.rs", "navigators_epoch"),
    ("nav/inertial.rs", "turn"),
    ("nav/inertial.rs", "motion"),
    ("nav/inertial.rs", "follow"),
    ("nav/inertial.rs", "enter_stop"),
    ("nav/inertial.rs", "leave_stop"),
    ("nav/live/bank.rs", "commit"),
    ("nav/live/bank.rs", "emit_oldest"),
    ("nav/live/bank.rs", "emit"),
    ("nav/live/bank.rs", "input_slot"),
    ("nav/live/bank.rs", "push_with"),
    ("nav/live/bank.rs", "take_ref"),
    ("nav/live/bank.rs", "flush_with"),
    ("dsp/trig.rs", "kernel_lanes"),
    ("dsp/ring.rs", "push"),
    ("nav/zupt.rs", "verdict"),
    ("nav/encoder.rs", "step"),
];

/// The name of the first function declared at or after line `from`.
fn next_fn(lines: &[&str], from: usize) -> Option<String> {
    lines[from..].iter().find_map(|l| {
        let k = l.find("fn ")?;
        let rest = &l[k + 3..];
        let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_'))?;
        Some(rest[..end].to_string())
    })
}

const TRICKS: [&str; 6] = [
    "inline(always)",
    "target_feature(enable",
    "core::arch",
    "std::arch",
    "unsafe",
    "unsafe_code",
];

/// Longest `nav` file, lines of non-test code.
const MAX_NAV_LINES: usize = 700;

/// `src/`-relative path and text of every `.rs` file under `dir`.
fn sources(dir: &Path) -> Vec<(String, String)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
            .map(|e| e.expect("dir entry").path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(root).expect("under src").to_string_lossy();
                let text = std::fs::read_to_string(&p).expect("read source");
                out.push((rel.replace('\\', "/"), text));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out
}

/// The code of a file without its `#[cfg(test)] mod tests` and without comments.
fn code_lines(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let lines: Vec<&str> = text.lines().collect();
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i].trim_start();
        if l.starts_with("#[cfg(test)]")
            && lines
                .get(i + 1)
                .is_some_and(|n| n.trim_start().starts_with("mod tests"))
        {
            break;
        }
        let code = match l.find("//") {
            Some(k) => &l[..k],
            None => l,
        };
        if !code.trim().is_empty() {
            out.push(code);
        }
        i += 1;
    }
    out
}

fn trick_violations(files: &[(String, String)]) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in files {
        if TRICKS_ALLOWED.contains(&path.as_str()) {
            continue;
        }
        // test modules too: a trick in a test is still a trick in the crate
        let lines: Vec<&str> = text.lines().collect();
        for (n, line) in lines.iter().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for t in TRICKS {
                if code.contains(t) {
                    if t == "inline(always)"
                        && next_fn(&lines, n)
                            .is_some_and(|f| DRAIN_INLINED.contains(&(path.as_str(), f.as_str())))
                    {
                        continue;
                    }
                    out.push(format!("{path}:{}: `{t}` outside the allowed files", n + 1));
                }
            }
        }
    }
    out
}

/// The file a `crate::a::b::…` path names: the longest prefix that is a module file.
fn module_file(files: &BTreeSet<&str>, path: &[&str]) -> Option<String> {
    for k in (1..=path.len()).rev() {
        let p = path[..k].join("/");
        for cand in [format!("{p}.rs"), format!("{p}/mod.rs")] {
            if files.contains(cand.as_str()) {
                return Some(cand);
            }
        }
    }
    None
}

/// Edges `file → file` of the non-test `crate::` paths.
fn import_graph(files: &[(String, String)]) -> BTreeMap<String, BTreeSet<String>> {
    let names: BTreeSet<&str> = files.iter().map(|(p, _)| p.as_str()).collect();
    let mut graph = BTreeMap::new();
    for (path, text) in files {
        let mut to = BTreeSet::new();
        let code = code_lines(text).join("\n");
        // `use crate::a::{b::C, d}` and inline `crate::a::b::f(...)`: the module path is
        // what follows `crate::` up to the first character that is not a path one
        for (k, _) in code.match_indices("crate::") {
            let rest = &code[k + "crate::".len()..];
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .unwrap_or(rest.len());
            let segs: Vec<&str> = rest[..end].split("::").filter(|s| !s.is_empty()).collect();
            if let Some(f) = module_file(&names, &segs) {
                if &f != path {
                    to.insert(f);
                }
            }
        }
        graph.insert(path.clone(), to);
    }
    graph
}

/// One circle of the graph, if any (as the files along it).
fn find_circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        n: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        mark: &mut BTreeMap<String, Mark>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        mark.insert(n.to_string(), Mark::Open);
        stack.push(n.to_string());
        for m in graph.get(n).into_iter().flatten() {
            match mark.get(m).copied().unwrap_or(Mark::New) {
                Mark::Open => {
                    let i = stack.iter().position(|s| s == m).expect("on the stack");
                    let mut c = stack[i..].to_vec();
                    c.push(m.clone());
                    return Some(c);
                }
                Mark::New => {
                    if let Some(c) = visit(m, graph, mark, stack) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        stack.pop();
        mark.insert(n.to_string(), Mark::Done);
        None
    }
    let mut mark = BTreeMap::new();
    for n in graph.keys() {
        if mark.get(n).copied().unwrap_or(Mark::New) == Mark::New {
            if let Some(c) = visit(n, graph, &mut mark, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

fn long_nav_files(files: &[(String, String)]) -> Vec<String> {
    files
        .iter()
        .filter(|(p, _)| p.starts_with("nav/"))
        .filter_map(|(p, t)| {
            let n = code_lines(t).len();
            (n > MAX_NAV_LINES).then(|| format!("{p}: {n} lines of non-test code"))
        })
        .collect()
}

fn crate_sources() -> Vec<(String, String)> {
    sources(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
}

#[test]
fn speed_tricks_live_only_in_the_lanes_and_the_dispatch_points() {
    let v = trick_violations(&crate_sources());
    assert!(v.is_empty(), "{}", v.join("\n"));
}

#[test]
fn crate_imports_form_no_circle() {
    let files = crate_sources();
    let graph = import_graph(&files);
    assert!(graph.len() > 30, "{} files", graph.len());
    assert!(graph["nav/inertial.rs"].contains("nav/mechanize.rs"));
    if let Some(c) = find_circle(&graph) {
        panic!("import circle: {}", c.join(" → "));
    }
}

#[test]
fn nav_files_stay_short() {
    let v = long_nav_files(&crate_sources());
    assert!(v.is_empty(), "{}", v.join("\n"));
}

#[test]
fn planted_violations_are_caught() {
    let mut files = crate_sources();
    let at = |files: &[(String, String)], p: &str| {
        files
            .iter()
            .position(|(f, _)| f == p)
            .unwrap_or_else(|| panic!("{p} missing"))
    };
    // a speed trick in a stage file
    let mut tricked = files.clone();
    let i = at(&tricked, "nav/zupt.rs");
    tricked[i]
        .1
        .push_str("\n#[inline(always)]\nfn planted() {}\n");
    // (and a drain-inlined name in a file where it is not one)
    let j = at(&tricked, "nav/spse.rs");
    tricked[j].1.push_str("\n#[inline(always)]\nfn push() {}\n");
    let v = trick_violations(&tricked);
    assert_eq!(v.len(), 2, "{v:?}");
    assert!(v.iter().any(|x| x.starts_with("nav/zupt.rs:")), "{v:?}");
    assert!(v.iter().any(|x| x.starts_with("nav/spse.rs:")), "{v:?}");
    // the same in a comment is not code
    let mut commented = files.clone();
    commented[i]
        .1
        .push_str("\n// #[inline(always)] would be refused here\n");
    assert!(trick_violations(&commented).is_empty());
    // an import back up the pipeline: mechanize → live
    let k = at(&files, "nav/mechanize.rs");
    files[k].1 = format!("use crate::nav::live::LivePipeline;\n{}", files[k].1);
    let c = find_circle(&import_graph(&files)).expect("planted circle caught");
    assert!(c.iter().any(|f| f == "nav/mechanize.rs"), "{c:?}");
    // an import in a test module does not count
    let mut files = crate_sources();
    let k = at(&files, "nav/mechanize.rs");
    files[k]
        .1
        .push_str("\n#[cfg(test)]\nmod tests {\n    use crate::nav::live::LivePipeline;\n}\n");
    // (the file has its own test module first; the planted one is after it)
    assert!(find_circle(&import_graph(&files)).is_none());
    // a long stage file
    let mut long = crate_sources();
    let z = at(&long, "nav/zupt.rs");
    let filler = "const X: u8 = 0;\n".repeat(MAX_NAV_LINES + 1);
    long[z].1 = filler;
    assert_eq!(long_nav_files(&long).len(), 1);
}
