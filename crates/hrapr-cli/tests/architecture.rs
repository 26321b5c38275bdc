//! docs/ARCHITECTURE.md's list of crate dependencies is the manifests' own: every workspace
//! crate (and `python/`) is listed with exactly the hrapr crates its `[dependencies]` name, and
//! each appears after everything it depends on (data flows one way); clap is the binary's
//! alone; no two files of a crate import each other.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The package name and the hrapr crates of `[dependencies]` of a manifest.
fn manifest_deps(path: &Path) -> (String, BTreeSet<String>) {
    let text = std::fs::read_to_string(path).unwrap();
    let (mut name, mut deps, mut section) = (None, BTreeSet::new(), String::new());
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.to_string();
        } else if section == "[package]" && line.starts_with("name") {
            name = line.split('"').nth(1).map(str::to_string);
        } else if section == "[dependencies]" && line.starts_with("hrapr-") {
            let dep = line.split(['.', ' ', '=']).next();
            deps.insert(dep.unwrap().to_string());
        }
    }
    (name.expect("a package name"), deps)
}

/// Every workspace crate's manifest and `python/`'s.
fn manifests() -> Vec<std::path::PathBuf> {
    let mut manifests: Vec<_> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path().join("Cargo.toml"))
        .filter(|p| p.is_file())
        .collect();
    manifests.push(root().join("python/Cargo.toml"));
    manifests
}

/// `crate → dependencies` in the order ARCHITECTURE.md lists them.
fn documented() -> Vec<(String, BTreeSet<String>)> {
    let text = std::fs::read_to_string(root().join("docs/ARCHITECTURE.md")).unwrap();
    let start = text
        .find("<!-- crate dependencies -->")
        .expect("the list's start marker");
    let end = text
        .find("<!-- end crate dependencies -->")
        .expect("the list's end marker");
    text[start..end]
        .lines()
        .filter_map(|l| l.strip_prefix("- `"))
        .map(|l| {
            let (name, rest) = l.split_once('`').unwrap();
            let deps = rest
                .split_once(':')
                .unwrap()
                .1
                .split(',')
                .map(|d| d.trim().trim_matches('`').to_string())
                .filter(|d| d.starts_with("hrapr-"))
                .collect();
            (name.to_string(), deps)
        })
        .collect()
}

#[test]
fn architecture_lists_the_manifests_dependencies_in_flow_order() {
    let manifests = manifests();
    let actual: BTreeMap<String, BTreeSet<String>> =
        manifests.iter().map(|p| manifest_deps(p)).collect();
    let listed = documented();
    let as_map: BTreeMap<_, _> = listed.iter().cloned().collect();
    assert_eq!(as_map, actual, "docs/ARCHITECTURE.md's dependency list");
    for (i, (name, deps)) in listed.iter().enumerate() {
        for d in deps {
            let at = listed.iter().position(|(n, _)| n == d).unwrap();
            assert!(at < i, "{name} depends on {d}, listed after it");
        }
    }
}

/// Flags are the binary's: `clap` is a dependency of hrapr-cli and of no other manifest (the
/// libraries know nothing of flags; their settings own their defaults).
#[test]
fn clap_is_the_binarys() {
    let mut with_clap = BTreeSet::new();
    let manifests = manifests();
    for m in &manifests {
        let text = std::fs::read_to_string(m).unwrap();
        let (name, _) = manifest_deps(m);
        if text.lines().any(|l| l.trim_start().starts_with("clap")) {
            with_clap.insert(name);
        }
    }
    let allowed = BTreeSet::from(["hrapr-cli".to_string()]);
    assert_eq!(with_clap, allowed, "the manifests that depend on clap");
}

/// A source file's module path within its crate (`demo::plan` for `src/demo/plan.rs`).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

/// The `.rs` files under `dir`.
fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module paths a file's code (not its comments or tests) names through `crate::` and
/// `super::`.
fn named_paths(text: &str, module: &[String]) -> Vec<Vec<String>> {
    let code = text.split("#[cfg(test)]").next().unwrap();
    let mut paths = Vec::new();
    for line in code.lines().filter(|l| !l.trim_start().starts_with("//")) {
        for (prefix, base) in [
            ("crate::", Vec::new()),
            ("super::", module[..module.len().saturating_sub(1)].to_vec()),
        ] {
            for (at, _) in line.match_indices(prefix) {
                let rest = &line[at + prefix.len()..];
                let end = rest
                    .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == ':'))
                    .unwrap_or(rest.len());
                let mut path = base.clone();
                path.extend(
                    rest[..end]
                        .split("::")
                        .filter(|s| !s.is_empty())
                        .map(str::to_string),
                );
                paths.push(path);
            }
        }
    }
    paths
}

/// No two source files of a crate import each other (data flows one way inside a crate too).
#[test]
fn no_two_files_import_each_other() {
    let mut circles = Vec::new();
    for entry in std::fs::read_dir(root().join("crates")).unwrap() {
        let src = entry.unwrap().path().join("src");
        if !src.is_dir() {
            continue;
        }
        let mut files = Vec::new();
        rust_files(&src, &mut files);
        let modules: BTreeSet<Vec<String>> = files.iter().map(|f| module_of(&src, f)).collect();
        let mut uses: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
        for f in &files {
            let module = module_of(&src, f);
            let text = std::fs::read_to_string(f).unwrap();
            for path in named_paths(&text, &module) {
                // The longest prefix that is a file's module.
                let target = (1..=path.len())
                    .rev()
                    .map(|k| path[..k].to_vec())
                    .find(|p| modules.contains(p));
                if let Some(t) = target.filter(|t| *t != module) {
                    uses.entry(module.clone()).or_default().insert(t);
                }
            }
        }
        for (a, targets) in &uses {
            for b in targets {
                if a < b && uses.get(b).is_some_and(|t| t.contains(a)) {
                    circles.push(format!(
                        "{}: {} <-> {}",
                        src.display(),
                        a.join("::"),
                        b.join("::")
                    ));
                }
            }
        }
    }
    assert!(
        circles.is_empty(),
        "files that import each other: {circles:#?}"
    );
}
