//! No module cycle anywhere in the workspace: within each crate, the modules at each level (the
//! crate's top-level modules; the submodules of each module) import each other one way only.
//! A parent and its own child may use each other (a child sees its parent's types, the parent
//! declares and uses the child): that is one module split in files, not a cycle. Read from the
//! sources: `crate::` paths, `use crate::{...}` groups and `super::` paths of every file
//! outside its tests.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module's path in its crate (`["live", "core"]`).
type Module = Vec<String>;

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Whether a file holds only tests (declared under `#[cfg(test)]` by its parent).
fn test_only(p: &Path) -> bool {
    let name = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    name == "tests" || name.starts_with("tests_") || name.ends_with("_tests")
}

/// The module a file is: `live/core.rs` → live::core; `mod.rs`, `lib.rs`, `main.rs` are their
/// directory's module.
fn module_of(rel: &Path) -> Module {
    let mut m: Module = rel
        .with_extension("")
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        m.pop();
    }
    m
}

/// A file's code: what comes before its tests, without comment lines.
fn code_of(text: &str) -> String {
    let code = text.split("#[cfg(test)]").next().unwrap_or("");
    code.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The `a::b::c` path segments at the start of `rest`.
fn segments(rest: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut r = rest;
    loop {
        let n = r
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(r.len());
        if n == 0 {
            break;
        }
        out.push(r[..n].to_string());
        match r[n..].strip_prefix("::") {
            Some(next) => r = next,
            None => break,
        }
    }
    out
}

/// The longest prefix of `path` that is a module of the crate.
fn known_prefix(path: &[String], known: &BTreeSet<Module>) -> Option<Module> {
    (1..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|m| known.contains(m))
}

/// The items of a `{a, b::{c, d}, e::f}` group: each one's leading path.
fn group_items(group: &str) -> Vec<Vec<String>> {
    let (mut depth, mut start, mut out) = (0, 0, Vec::new());
    for (i, c) in group.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                out.push(segments(group[start..i].trim()));
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(segments(group[start..].trim()));
    out
}

/// The modules `code` (of module `me`) refers to.
fn references(code: &str, me: &Module, known: &BTreeSet<Module>) -> BTreeSet<Module> {
    let mut out = BTreeSet::new();
    for (at, _) in code.match_indices("crate::") {
        let rest = &code[at + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // The group ends where its braces balance.
            let mut depth = 1;
            let end = group
                .char_indices()
                .find(|&(_, c)| {
                    depth += i32::from(c == '{') - i32::from(c == '}');
                    depth == 0
                })
                .map_or(group.len(), |(i, _)| i);
            for item in group_items(&group[..end]) {
                out.extend(known_prefix(&item, known));
            }
        } else {
            out.extend(known_prefix(&segments(rest), known));
        }
    }
    for (at, _) in code.match_indices("super::") {
        // Only the first `super::` of a chain starts a path.
        if code[..at].ends_with("super::") {
            continue;
        }
        let mut base = me.clone();
        let mut rest = &code[at..];
        while let Some(r) = rest.strip_prefix("super::") {
            base.pop();
            rest = r;
        }
        let mut path = base;
        path.extend(segments(rest));
        out.extend(known_prefix(&path, known));
    }
    out
}

/// The modules of a crate's `src` and what each refers to.
fn crate_graph(src: &Path) -> BTreeMap<Module, BTreeSet<Module>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.retain(|p| !test_only(p));
    let modules: Vec<(PathBuf, Module)> = files
        .iter()
        .map(|p| (p.clone(), module_of(p.strip_prefix(src).unwrap())))
        .collect();
    let known: BTreeSet<Module> = modules.iter().map(|(_, m)| m.clone()).collect();
    modules
        .into_iter()
        .filter(|(_, m)| !m.is_empty())
        .map(|(p, m)| {
            let code = code_of(&std::fs::read_to_string(&p).unwrap());
            let refs = references(&code, &m, &known);
            (m, refs)
        })
        .collect()
}

/// The graph between modules at `depth` (a module counts as its ancestor at that depth);
/// references between a module and its own ancestor or descendant are left out.
fn at_depth(
    g: &BTreeMap<Module, BTreeSet<Module>>,
    depth: usize,
) -> BTreeMap<Module, BTreeSet<Module>> {
    let cut = |m: &Module| m[..m.len().min(depth)].to_vec();
    let mut out: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    for (from, tos) in g {
        let a = cut(from);
        for to in tos {
            let b = cut(to);
            let related = a.starts_with(&b) || b.starts_with(&a);
            if !related {
                out.entry(a.clone()).or_default().insert(b);
            }
        }
    }
    out
}

/// The strongly connected components of more than one module (Tarjan).
fn cycles(g: &BTreeMap<Module, BTreeSet<Module>>) -> Vec<Vec<Module>> {
    struct Tarjan<'a> {
        g: &'a BTreeMap<Module, BTreeSet<Module>>,
        index: BTreeMap<Module, usize>,
        low: BTreeMap<Module, usize>,
        stack: Vec<Module>,
        on: BTreeSet<Module>,
        out: Vec<Vec<Module>>,
    }
    impl Tarjan<'_> {
        fn visit(&mut self, v: &Module) {
            let i = self.index.len();
            self.index.insert(v.clone(), i);
            self.low.insert(v.clone(), i);
            self.stack.push(v.clone());
            self.on.insert(v.clone());
            let next: Vec<Module> = self.g.get(v).into_iter().flatten().cloned().collect();
            for w in &next {
                if !self.index.contains_key(w) {
                    self.visit(w);
                    let lw = self.low[w];
                    let lv = self.low.get_mut(v).unwrap();
                    *lv = (*lv).min(lw);
                } else if self.on.contains(w) {
                    let iw = self.index[w];
                    let lv = self.low.get_mut(v).unwrap();
                    *lv = (*lv).min(iw);
                }
            }
            if self.low[v] == self.index[v] {
                let mut comp = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on.remove(&w);
                    let done = &w == v;
                    comp.push(w);
                    if done {
                        break;
                    }
                }
                if comp.len() > 1 {
                    comp.sort();
                    self.out.push(comp);
                }
            }
        }
    }
    let mut t = Tarjan {
        g,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    let nodes: BTreeSet<Module> = g.keys().chain(g.values().flatten()).cloned().collect();
    for v in &nodes {
        if !t.index.contains_key(v) {
            t.visit(v);
        }
    }
    t.out
}

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = Vec::new();
    let mut edges = 0;
    for krate in ["trajectories/src", "controller/src", "server/src", "src"] {
        let g = crate_graph(&root.join(krate));
        for depth in [1, 2, 3] {
            let level = at_depth(&g, depth);
            edges += level.values().map(BTreeSet::len).sum::<usize>();
            for c in cycles(&level) {
                let names: Vec<String> = c.iter().map(|m| m.join("::")).collect();
                found.push(format!("{krate}: {}", names.join(" ↔ ")));
            }
        }
    }
    // The reader sees the workspace's references (not an empty graph that cannot fail).
    assert!(edges > 200, "only {edges} references read");
    found.dedup();
    assert!(found.is_empty(), "module cycles:\n{}", found.join("\n"));
}

#[test]
fn the_reader_finds_a_cycle_where_there_is_one() {
    let known: BTreeSet<Module> = [
        vec!["a".into()],
        vec!["b".into()],
        vec!["b".into(), "c".into()],
    ]
    .into_iter()
    .collect();
    let a = references("use crate::{b::c::Thing, x};", &vec!["a".into()], &known);
    assert_eq!(
        a,
        [vec!["b".to_string(), "c".to_string()]]
            .into_iter()
            .collect()
    );
    let c = references(
        "fn f() { super::super::a::g() }",
        &vec!["b".into(), "c".into()],
        &known,
    );
    assert_eq!(c, [vec!["a".to_string()]].into_iter().collect());
    let g: BTreeMap<Module, BTreeSet<Module>> = [
        (vec!["a".to_string()], a),
        (vec!["b".to_string(), "c".to_string()], c),
    ]
    .into_iter()
    .collect();
    assert_eq!(cycles(&at_depth(&g, 1)).len(), 1);
    assert!(cycles(&at_depth(&g, 2)).len() == 1);
}
