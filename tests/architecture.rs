//! The library's shape, read from its source with a Rust parser (`syn`):
//!
//! - **Layers.** Bottom up — model, kernel, engine, study, analysis, report — each
//!   module imports only the layers before it (its own is fine). Every file is read
//!   whole; items under `#[cfg(test)]` (test modules inline or in their own files,
//!   which may build fixtures from any layer) are left out by the parser, not by
//!   where a line stands.
//! - **No circles inside a folder.** For every folder, its files and subfolders are the
//!   nodes and "something in X names something in Y" the edges; a strongly connected
//!   set of two or more is a circle. The binary's modules are checked the same way.
//!
//! A path is what `use` trees and the code name (`crate::…`, `super::…`, `self::…`,
//! and `hexrobust::…` from the binary), resolved to the deepest module that exists.
//! Paths written only inside macro invocations (`format!`, `vec!`) are not parsed;
//! every other path is.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use syn::visit::Visit;

const LAYERS: [&str; 6] = ["model", "kernel", "engine", "study", "analysis", "report"];

/// The one circle the library still has, and why: the Monte Carlo summary
/// (`analysis/montecarlo.rs`) embeds its verdict and runs its shards, replays and
/// rare-event resolution, while those, the design, worst-case, gain-study and sweep
/// analyses build on its rows and metrics. The remedy is a summary below them and a
/// pipeline that composes verdicts above; until then this test holds the circle to
/// exactly these files, so that it cannot grow, and fails once it is gone (so that the
/// entry is removed).
const KNOWN_CIRCLES: &[&[&str]] = &[&[
    "analysis::design",
    "analysis::gain_study",
    "analysis::montecarlo",
    "analysis::rare",
    "analysis::replay",
    "analysis::shards",
    "analysis::sweep",
    "analysis::verdict",
    "analysis::worst_case",
]];

/// A module path, e.g. `["analysis", "montecarlo"]`; the crate root is `[]`.
type Module = Vec<String>;

/// One source file: its module, and which crate it belongs to.
struct File {
    path: PathBuf,
    module: Module,
    bin: bool,
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module of a file at `rel` below its crate's root folder.
fn module_of(rel: &Path) -> Module {
    let mut m: Module = rel
        .components()
        .map(|c| {
            c.as_os_str()
                .to_string_lossy()
                .trim_end_matches(".rs")
                .to_string()
        })
        .collect();
    if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        m.pop();
    }
    m
}

fn is_cfg_test(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("cfg")
            && a.parse_args::<syn::Meta>()
                .is_ok_and(|m| m.path().is_ident("test"))
    })
}

/// Every path a file names (outside `#[cfg(test)]` items), as written, and the child
/// modules it declares under `#[cfg(test)]` (files that are test code).
#[derive(Default)]
struct Names {
    paths: Vec<Vec<String>>,
    test_modules: Vec<String>,
}

impl<'ast> Visit<'ast> for Names {
    fn visit_item(&mut self, i: &'ast syn::Item) {
        let attrs = match i {
            syn::Item::Mod(m) => &m.attrs,
            syn::Item::Fn(f) => &f.attrs,
            syn::Item::Use(u) => &u.attrs,
            syn::Item::Impl(x) => &x.attrs,
            syn::Item::Struct(x) => &x.attrs,
            syn::Item::Enum(x) => &x.attrs,
            syn::Item::Const(x) => &x.attrs,
            syn::Item::Static(x) => &x.attrs,
            syn::Item::Trait(x) => &x.attrs,
            syn::Item::Type(x) => &x.attrs,
            syn::Item::Macro(x) => &x.attrs,
            _ => return syn::visit::visit_item(self, i),
        };
        if is_cfg_test(attrs) {
            if let syn::Item::Mod(m) = i {
                if m.content.is_none() {
                    self.test_modules.push(m.ident.to_string());
                }
            }
            return;
        }
        syn::visit::visit_item(self, i);
    }
    fn visit_impl_item(&mut self, i: &'ast syn::ImplItem) {
        if let syn::ImplItem::Fn(f) = i {
            if is_cfg_test(&f.attrs) {
                return;
            }
        }
        syn::visit::visit_impl_item(self, i);
    }
    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        fn walk(prefix: &mut Vec<String>, t: &syn::UseTree, out: &mut Vec<Vec<String>>) {
            match t {
                syn::UseTree::Path(p) => {
                    prefix.push(p.ident.to_string());
                    walk(prefix, &p.tree, out);
                    prefix.pop();
                }
                syn::UseTree::Name(n) => {
                    let mut v = prefix.clone();
                    if n.ident != "self" {
                        v.push(n.ident.to_string());
                    }
                    out.push(v);
                }
                syn::UseTree::Rename(r) => {
                    let mut v = prefix.clone();
                    v.push(r.ident.to_string());
                    out.push(v);
                }
                syn::UseTree::Glob(_) => out.push(prefix.clone()),
                syn::UseTree::Group(g) => g.items.iter().for_each(|t| walk(prefix, t, out)),
            }
        }
        walk(&mut Vec::new(), &u.tree, &mut self.paths);
    }
    fn visit_path(&mut self, p: &'ast syn::Path) {
        self.paths
            .push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        syn::visit::visit_path(self, p);
    }
}

/// `path` as named in a file of module `own`, resolved to the deepest module of
/// `modules` it reaches; `None` for paths outside the crate (std, dependencies, local
/// names).
fn resolve(
    own: &[String],
    path: &[String],
    modules: &BTreeSet<Module>,
    lib_from_bin: bool,
) -> Option<(bool, Module)> {
    let (mut base, rest, to_lib): (Module, &[String], bool) = match path.first().map(String::as_str)? {
        "crate" => (Vec::new(), &path[1..], false),
        "hexrobust" if lib_from_bin => (Vec::new(), &path[1..], true),
        "self" => (own.to_vec(), &path[1..], false),
        "super" => {
            let mut b = own.to_vec();
            let mut k = 0;
            while path.get(k).is_some_and(|s| s == "super") {
                b.pop();
                k += 1;
            }
            (b, &path[k..], false)
        }
        _ => return None,
    };
    let _ = &mut base;
    let mut at = base;
    for seg in rest {
        let mut next = at.clone();
        next.push(seg.clone());
        if modules.contains(&next) {
            at = next;
        } else {
            break;
        }
    }
    Some((to_lib, at))
}

/// The files of the library and of the binary with what each names, resolved.
struct Crate {
    files: Vec<(File, Vec<(bool, Module)>)>,
}

fn read_crate() -> Crate {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut paths = Vec::new();
    sources(&root, &mut paths);
    paths.sort();
    let bin_root = root.join("bin").join("hexrobust");
    let mut files: Vec<File> = paths
        .into_iter()
        .filter_map(|p| {
            if let Ok(rel) = p.strip_prefix(&bin_root) {
                Some(File {
                    module: module_of(rel),
                    path: p.clone(),
                    bin: true,
                })
            } else if p.starts_with(root.join("bin")) {
                None
            } else {
                let rel = p.strip_prefix(&root).unwrap().to_path_buf();
                Some(File {
                    module: module_of(&rel),
                    path: p,
                    bin: false,
                })
            }
        })
        .collect();
    let mut parsed = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(&f.path).unwrap();
        let ast = syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", f.path.display()));
        let mut n = Names::default();
        n.visit_file(&ast);
        parsed.push(n);
    }
    // files declared by `#[cfg(test)] mod x;` are test code, and so is what is below them
    let mut test_roots: Vec<(bool, Module)> = Vec::new();
    for (f, n) in files.iter().zip(&parsed) {
        for t in &n.test_modules {
            let mut m = f.module.clone();
            m.push(t.clone());
            test_roots.push((f.bin, m));
        }
    }
    let is_test = |f: &File| {
        test_roots
            .iter()
            .any(|(b, m)| *b == f.bin && f.module.starts_with(m))
    };
    let lib_modules: BTreeSet<Module> = files
        .iter()
        .filter(|f| !f.bin)
        .map(|f| f.module.clone())
        .collect();
    let bin_modules: BTreeSet<Module> = files.iter().filter(|f| f.bin).map(|f| f.module.clone()).collect();
    let mut out = Vec::new();
    for (f, n) in files.drain(..).zip(parsed) {
        if is_test(&f) {
            continue;
        }
        let mut targets = BTreeSet::new();
        for p in &n.paths {
            let own_modules = if f.bin { &bin_modules } else { &lib_modules };
            let hit = match resolve(&f.module, p, own_modules, f.bin) {
                Some((true, _)) => resolve(
                    &[],
                    &{
                        let mut q = p.clone();
                        q[0] = "crate".into();
                        q
                    },
                    &lib_modules,
                    false,
                )
                .map(|(_, m)| (true, m)),
                other => other.map(|(_, m)| (f.bin, m)),
            };
            if let Some(h) = hit {
                targets.insert(h);
            }
        }
        out.push((f, targets.into_iter().collect()));
    }
    Crate { files: out }
}

fn layer(m: &[String]) -> Option<usize> {
    LAYERS.iter().position(|l| m.first().is_some_and(|f| f == l))
}

/// Strongly connected sets of two or more nodes (Tarjan), each sorted.
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'g> {
        g: &'g BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'g str, usize>,
        low: BTreeMap<&'g str, usize>,
        stack: Vec<&'g str>,
        on: BTreeSet<&'g str>,
        out: Vec<Vec<String>>,
    }
    fn go<'g>(t: &mut T<'g>, v: &'g str) {
        let i = t.index.len();
        t.index.insert(v, i);
        t.low.insert(v, i);
        t.stack.push(v);
        t.on.insert(v);
        for w in &t.g[v] {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                go(t, w);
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
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !t.index.contains_key(v.as_str()) {
            go(&mut t, v);
        }
    }
    t.out.sort();
    t.out
}

/// The circles of every folder of one crate: nodes `folder::child`, an edge where a
/// file at or below one child names a module at or below another.
fn folder_circles(c: &Crate, bin: bool) -> Vec<Vec<String>> {
    let files: Vec<&(File, Vec<(bool, Module)>)> = c.files.iter().filter(|(f, _)| f.bin == bin).collect();
    let folders: BTreeSet<Module> = files
        .iter()
        .filter(|(f, _)| !f.module.is_empty())
        .map(|(f, _)| f.module[..f.module.len() - 1].to_vec())
        .collect();
    let name = |m: &[String]| {
        let s = m.join("::");
        if bin {
            format!("bin::{s}")
        } else {
            s
        }
    };
    let mut all = Vec::new();
    for folder in folders {
        let depth = folder.len() + 1;
        let child = |m: &Module| (m.len() >= depth && m.starts_with(&folder)).then(|| m[..depth].to_vec());
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (f, targets) in &files {
            let Some(from) = child(&f.module) else { continue };
            let from = name(&from);
            g.entry(from.clone()).or_default();
            for (to_lib, t) in targets {
                if *to_lib != bin {
                    continue;
                }
                if let Some(to) = child(t) {
                    let to = name(&to);
                    if to != from {
                        g.entry(to.clone()).or_default();
                        g.get_mut(&from).unwrap().insert(to);
                    }
                }
            }
        }
        all.extend(circles(&g));
    }
    all
}

#[test]
fn no_layer_imports_a_layer_above_it() {
    let c = read_crate();
    let mut problems = Vec::new();
    let mut checked = 0;
    for (f, targets) in &c.files {
        if f.bin {
            continue;
        }
        let Some(own) = layer(&f.module) else { continue };
        checked += 1;
        for (_, t) in targets {
            if let Some(l) = layer(t) {
                if l > own {
                    problems.push(format!(
                        "{}: {} names crate::{}",
                        f.path.display(),
                        LAYERS[own],
                        t.join("::")
                    ));
                }
            }
        }
    }
    assert!(
        checked > 60,
        "only {checked} files were checked: has the layout moved?"
    );
    assert!(
        problems.is_empty(),
        "imports pointing up a layer:\n{}",
        problems.join("\n")
    );
}

#[test]
fn no_files_import_each_other_in_a_circle() {
    let c = read_crate();
    let mut found = folder_circles(&c, false);
    found.extend(folder_circles(&c, true));
    let known: Vec<Vec<String>> = KNOWN_CIRCLES
        .iter()
        .map(|k| k.iter().map(|s| s.to_string()).collect())
        .collect();
    let new: Vec<&Vec<String>> = found.iter().filter(|f| !known.contains(f)).collect();
    let gone: Vec<&Vec<String>> = known.iter().filter(|k| !found.contains(k)).collect();
    assert!(
        new.is_empty() && gone.is_empty(),
        "circles inside a folder (files that name each other round a loop):\n{}\n\
         known circles no longer found as listed (update KNOWN_CIRCLES):\n{}",
        new.iter().map(|c| c.join(" ⇄ ")).collect::<Vec<_>>().join("\n"),
        gone.iter().map(|c| c.join(" ⇄ ")).collect::<Vec<_>>().join("\n"),
    );
}

/// The checker itself, on a crate built in memory: a path pointing up a layer and a
/// circle of two files are found; a path in a test module and one in a comment are
/// not.
#[test]
fn the_checker_finds_back_pointers_and_circles_and_skips_tests() {
    let src = r#"
        use crate::model::plant;
        // crate::report in a comment
        /// crate::report in a doc comment
        fn f() { let _ = crate::analysis::bound::eta_min; }
        #[cfg(test)]
        mod tests { use crate::report; }
        #[cfg(test)]
        mod probes;
    "#;
    let mut n = Names::default();
    n.visit_file(&syn::parse_file(src).unwrap());
    let modules: BTreeSet<Module> = [
        vec!["model".to_string()],
        vec!["model".into(), "plant".into()],
        vec!["analysis".into()],
        vec!["analysis".into(), "bound".into()],
        vec!["report".into()],
    ]
    .into_iter()
    .collect();
    let own = vec!["kernel".to_string()];
    let hits: BTreeSet<Module> = n
        .paths
        .iter()
        .filter_map(|p| resolve(&own, p, &modules, false).map(|(_, m)| m))
        .collect();
    assert!(hits.contains(&vec!["analysis".to_string(), "bound".to_string()]));
    assert!(hits.contains(&vec!["model".to_string(), "plant".to_string()]));
    assert!(!hits.contains(&vec!["report".to_string()]), "{hits:?}");
    assert_eq!(n.test_modules, vec!["probes".to_string()]);
    // super:: from a file resolves against its folder
    let sup = resolve(
        &["analysis".to_string(), "x".to_string()],
        &["super".to_string(), "bound".to_string(), "Bound".to_string()],
        &modules,
        false,
    );
    assert_eq!(
        sup,
        Some((false, vec!["analysis".to_string(), "bound".to_string()]))
    );
    // a two-node loop and a one-way edge
    let g: BTreeMap<String, BTreeSet<String>> = [
        ("a".to_string(), ["b".to_string()].into_iter().collect()),
        (
            "b".to_string(),
            ["a".to_string(), "c".to_string()].into_iter().collect(),
        ),
        ("c".to_string(), BTreeSet::new()),
    ]
    .into_iter()
    .collect();
    assert_eq!(circles(&g), vec![vec!["a".to_string(), "b".to_string()]]);
}
