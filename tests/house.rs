//! The house: no import circles between the files of a crate.
//!
//! A file imports another when it names an item through `crate::...` or `super::...` (in a `use`
//! or in a path) that lives in that file. Circles of such imports are what make a crate hard to
//! read from its data path: no file in a circle can be understood, tested or moved without the
//! others. Test modules (`#[cfg(test)] mod tests`) and comments do not count.
//!
//! Every crate is free of circles, the application and the campaign engine included; the test
//! fails on the first one that appears.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const CRATES: &[&str] = &[
    "src",
    "robot_models/src",
    "phantoms/src",
    "sim/src",
    "controllers/src",
    "worldmodel/src",
    "drivers/src",
    "faults/src",
    "scenarios/src",
    "python/src",
    "report/src",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of `file` under the crate's `src` (`[]` for lib.rs / main.rs).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|l| l == "mod") {
        parts.pop();
    }
    if parts.len() == 1 && (parts[0] == "lib" || parts[0] == "main") {
        parts.clear();
    }
    parts
}

/// The file that holds module path `parts` (its longest prefix that is a file).
fn file_of(src: &Path, parts: &[String]) -> Option<PathBuf> {
    (1..=parts.len()).rev().find_map(|n| {
        let base = parts[..n].iter().fold(src.to_path_buf(), |p, s| p.join(s));
        [base.with_extension("rs"), base.join("mod.rs")]
            .into_iter()
            .find(|f| f.is_file())
    })
}

/// The source without comments and without its trailing test module.
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => match text.find("#[cfg(test)]\npub(crate) mod tests") {
            Some(i) => &text[..i],
            None => text,
        },
    };
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn ident_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Paths after `prefix` (`crate::` or `super::`), as segments; `use crate::{a::b, c}` gives each.
fn paths_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().last();
        rest = &rest[i + prefix.len()..];
        // `x_crate::` is another name; the second `super::` of `super::super::` is part of a
        // path already taken.
        if before.is_some_and(|c| ident_char(c) || c == ':') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find("};").unwrap_or(group.len());
            for item in group[..end].split([',', '{', '}']) {
                let p: Vec<String> = item
                    .trim()
                    .split("::")
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty() && s.chars().all(ident_char))
                    .collect();
                if !p.is_empty() {
                    out.push(p);
                }
            }
            continue;
        }
        let len = rest
            .find(|c: char| !(ident_char(c) || c == ':'))
            .unwrap_or(rest.len());
        let p: Vec<String> = rest[..len]
            .split("::")
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect();
        if !p.is_empty() {
            out.push(p);
        }
    }
    out
}

/// Each file's imports of other files of the crate at `src`.
fn imports(src: &Path) -> BTreeMap<PathBuf, BTreeSet<PathBuf>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let mut graph = BTreeMap::new();
    for f in &files {
        let c = code(&std::fs::read_to_string(f).unwrap());
        let me = module_of(src, f);
        let parent: Vec<String> = me[..me.len().saturating_sub(1)].to_vec();
        let mut targets = BTreeSet::new();
        let crate_paths = paths_after(&c, "crate::");
        // `super::super::x` is x in the grandparent: one module up per leading `super`.
        let super_paths = paths_after(&c, "super::").into_iter().map(|p| {
            let ups = p.iter().take_while(|s| *s == "super").count();
            let base = &parent[..parent.len().saturating_sub(ups)];
            base.iter()
                .cloned()
                .chain(p[ups..].iter().cloned())
                .collect()
        });
        for p in crate_paths.into_iter().chain(super_paths) {
            if let Some(t) = file_of(src, &p) {
                if t != *f {
                    targets.insert(t);
                }
            }
        }
        graph.insert(f.clone(), targets);
    }
    graph
}

/// Strongly connected components with more than one file (Tarjan).
fn circles(graph: &BTreeMap<PathBuf, BTreeSet<PathBuf>>) -> Vec<BTreeSet<PathBuf>> {
    struct S<'a> {
        g: &'a BTreeMap<PathBuf, BTreeSet<PathBuf>>,
        index: BTreeMap<&'a PathBuf, usize>,
        low: BTreeMap<&'a PathBuf, usize>,
        stack: Vec<&'a PathBuf>,
        on: BTreeSet<&'a PathBuf>,
        next: usize,
        out: Vec<BTreeSet<PathBuf>>,
    }
    fn visit<'a>(s: &mut S<'a>, v: &'a PathBuf) {
        s.index.insert(v, s.next);
        s.low.insert(v, s.next);
        s.next += 1;
        s.stack.push(v);
        s.on.insert(v);
        if let Some(ws) = s.g.get(v) {
            for w in ws {
                let Some((w, _)) = s.g.get_key_value(w) else {
                    continue;
                };
                if !s.index.contains_key(w) {
                    visit(s, w);
                    let lw = s.low[w];
                    let lv = s.low.get_mut(v).unwrap();
                    *lv = (*lv).min(lw);
                } else if s.on.contains(w) {
                    let iw = s.index[w];
                    let lv = s.low.get_mut(v).unwrap();
                    *lv = (*lv).min(iw);
                }
            }
        }
        if s.low[v] == s.index[v] {
            let mut comp = BTreeSet::new();
            while let Some(w) = s.stack.pop() {
                s.on.remove(w);
                comp.insert(w.clone());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                s.out.push(comp);
            }
        }
    }
    let mut s = S {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.out
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn no_crate_has_an_import_circle() {
    let root = repo();
    let mut found = Vec::new();
    for c in CRATES {
        for comp in circles(&imports(&root.join(c))) {
            {
                found.push(
                    comp.iter()
                        .map(|f| f.strip_prefix(&root).unwrap().display().to_string())
                        .collect::<Vec<_>>()
                        .join(" <-> "),
                );
            }
        }
    }
    assert!(
        found.is_empty(),
        "import circles between files (move the shared type down into its own file rather \
         than importing upward):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_circle_finder_finds_a_planted_circle_and_a_clean_chain() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    std::fs::create_dir(src.join("m")).unwrap();
    let w = |p: &str, s: &str| std::fs::write(src.join(p), s).unwrap();
    w("lib.rs", "mod a;\nmod b;\nmod c;\nmod m;\n");
    w(
        "a.rs",
        "use crate::b::B;\n// crate::c::C in a comment does not count\n",
    );
    w("b.rs", "pub struct B;\nuse crate::{c::C, m::inner::I};\n");
    w("c.rs", "pub struct C;\nfn f() -> crate::a::A { todo!() }\n");
    w("m.rs", "pub mod inner;\n");
    w(
        "m/inner.rs",
        "pub struct I;\nuse super::super::c::C;\n#[cfg(test)]\nmod tests { use crate::b::B; }\n",
    );
    let comps = circles(&imports(src));
    assert_eq!(comps.len(), 1, "{comps:?}");
    let names: BTreeSet<String> = comps[0]
        .iter()
        .map(|f| f.strip_prefix(src).unwrap().display().to_string())
        .collect();
    // a -> b -> m/inner (through the `use` group) -> c (two modules up) -> a.
    assert_eq!(
        names,
        ["a.rs", "b.rs", "c.rs", "m/inner.rs"]
            .map(String::from)
            .into_iter()
            .collect()
    );
    // Without the back edge c -> a, no circle (the test module's import of b does not count).
    w("c.rs", "pub struct C;\n");
    assert!(circles(&imports(src)).is_empty());
}

/// What each crate must never depend on (the README's crate table and each crate's module doc):
/// dependencies point down, so the loop in `controllers` runs unchanged against the twin or the
/// arm, and nothing but the CLI sits above the campaign engine.
const NEVER: &[(&str, &[&str])] = &[
    (
        "robot_models",
        &[
            "phantoms",
            "sim",
            "controllers",
            "worldmodel",
            "drivers",
            "faults",
            "scenarios",
            "sonotwin",
        ],
    ),
    (
        "phantoms",
        &[
            "robot_models",
            "sim",
            "controllers",
            "worldmodel",
            "drivers",
            "faults",
            "scenarios",
            "sonotwin",
        ],
    ),
    (
        "controllers",
        &[
            "phantoms",
            "sim",
            "worldmodel",
            "drivers",
            "faults",
            "scenarios",
            "sonotwin",
        ],
    ),
    (
        "sim",
        &["worldmodel", "drivers", "faults", "scenarios", "sonotwin"],
    ),
    (
        "worldmodel",
        &[
            "robot_models",
            "phantoms",
            "sim",
            "drivers",
            "faults",
            "scenarios",
            "sonotwin",
        ],
    ),
    (
        "drivers",
        &[
            "phantoms",
            "sim",
            "worldmodel",
            "faults",
            "scenarios",
            "sonotwin",
        ],
    ),
    ("faults", &["worldmodel", "scenarios", "sonotwin"]),
    ("scenarios", &["sonotwin", "report", "sonotwin-python"]),
    // The Python package calls the campaign engine, as the CLI does, and sits beside it.
    ("python", &["sonotwin", "report"]),
    // The report reads results and stored runs (the engine's types) and nothing else.
    (
        "report",
        &[
            "robot_models",
            "phantoms",
            "sim",
            "controllers",
            "worldmodel",
            "drivers",
            "faults",
            "sonotwin",
        ],
    ),
];

/// The workspace crates a manifest names under `[dependencies]` (normal and build, not dev).
fn workspace_deps(manifest: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let doc: toml::Value = text.parse().unwrap();
    let names: BTreeSet<&str> = NEVER
        .iter()
        .map(|(c, _)| *c)
        .chain(["sonotwin", "sonotwin-python"])
        .collect();
    ["dependencies", "build-dependencies"]
        .iter()
        .filter_map(|t| doc.get(t).and_then(|d| d.as_table()))
        .flat_map(|d| d.keys().cloned())
        .filter(|k| names.contains(k.as_str()))
        .collect()
}

#[test]
fn crate_dependencies_point_down() {
    let root = repo();
    let mut bad = Vec::new();
    for (krate, never) in NEVER {
        let deps = workspace_deps(&root.join(krate).join("Cargo.toml"));
        for d in deps.iter().filter(|d| never.contains(&d.as_str())) {
            bad.push(format!("{krate} depends on {d}"));
        }
    }
    assert!(
        bad.is_empty(),
        "dependencies pointing up or sideways:\n{}",
        bad.join("\n")
    );
    // The check sees real manifests: the engine does depend on the crates it wires.
    let engine = workspace_deps(&root.join("scenarios/Cargo.toml"));
    for d in ["controllers", "sim", "faults", "drivers", "worldmodel"] {
        assert!(
            engine.contains(d),
            "scenarios' manifest lost {d}: {engine:?}"
        );
    }
}
