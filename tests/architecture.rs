//! The library's layers, bottom up — model, kernel, engine, study, analysis, report —
//! each importing only the layers before it. This test reads every source file under
//! `src/` (outside test code, which may build fixtures from any layer) and fails on a
//! `crate::<layer>` path that points up: to its own layer is fine, to a later one is not.

use std::path::{Path, PathBuf};

const LAYERS: [&str; 6] = ["model", "kernel", "engine", "study", "analysis", "report"];

fn layer_of(rel: &Path) -> Option<usize> {
    let first = rel.components().next()?.as_os_str().to_str()?;
    LAYERS.iter().position(|l| *l == first)
}

/// Every `crate::<layer>` that `source` (a file of layer `own`) refers to above itself,
/// with its line number. Test modules and comments are skipped.
fn back_pointers(source: &str, own: usize) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    for (n, line) in source.lines().enumerate() {
        let code = line.trim_start();
        if code.starts_with("#[cfg(test)]") {
            break;
        }
        if code.starts_with("//") {
            continue;
        }
        let code = code.split("//").next().unwrap_or("");
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if let Some(l) = LAYERS.iter().position(|x| *x == name) {
                if l > own {
                    found.push((n + 1, format!("crate::{name}")));
                }
            }
        }
    }
    found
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

#[test]
fn no_layer_imports_a_layer_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    let mut problems = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let Some(own) = layer_of(rel) else { continue };
        if rel.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        checked += 1;
        for (line, target) in back_pointers(&std::fs::read_to_string(f).unwrap(), own) {
            problems.push(format!(
                "src/{}:{line}: {} ({}) uses {target}",
                rel.display(),
                LAYERS[own],
                rel.display()
            ));
        }
    }
    assert!(
        checked > 30,
        "only {checked} files were checked: has the layout moved?"
    );
    assert!(
        problems.is_empty(),
        "imports pointing up a layer:\n{}",
        problems.join("\n")
    );
}

/// The checker itself: a back-pointing import is found, the same import from a layer
/// above is not, and neither are comments or test code.
#[test]
fn the_checker_finds_a_back_pointing_import() {
    let kernel = LAYERS.iter().position(|l| *l == "kernel").unwrap();
    let report = LAYERS.iter().position(|l| *l == "report").unwrap();
    let source = "use crate::model::plant;\nuse crate::analysis::bound::Analysis;\n// crate::report in a comment\n#[cfg(test)]\nuse crate::report;\n";
    assert_eq!(
        back_pointers(source, kernel),
        vec![(2, "crate::analysis".to_string())]
    );
    assert!(back_pointers(source, report).is_empty());
}
