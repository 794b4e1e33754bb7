//! The layer rule of ARCHITECTURE.md, "The layers of `common`": each layer uses only the
//! layers above it (math, security, trace, eval, sim, io, in that order; the root's shared
//! vocabulary is open to all), and no two modules import each other, directly or through
//! others; nor in the distributed wing's crates (wire, bridge, launch). Read from the source:
//! every `crate::` and `super::` path of every module's non-test code, a name the crate's root
//! re-exports taken to the module that defines it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, top first.
const LAYERS: [&str; 6] = ["math", "security", "trace", "eval", "sim", "io"];

/// A module of `common`: its path (`math::mpc`) and its non-test source.
struct Module {
    path: String,
    code: String,
}

impl Module {
    /// Its code with `super::` written out: `super::x` in `a::b` is `crate::a::x`.
    fn absolute_code(&self) -> String {
        let parent = self.path.rsplit_once("::").map_or("", |(p, _)| p);
        let sup = if parent.is_empty() {
            "crate::".to_string()
        } else {
            format!("crate::{parent}::")
        };
        self.code.replace("super::", &sup)
    }
}

fn modules() -> Vec<Module> {
    modules_of(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
}

/// The modules of the library whose sources are in `src` (a binary's `main.rs` is no module).
fn modules_of(src: &Path) -> Vec<Module> {
    let mut files = Vec::new();
    collect(src, &mut files);
    files
        .into_iter()
        .filter(|f| !f.ends_with("main.rs"))
        .map(|file| {
            let rel = file.strip_prefix(src).unwrap().with_extension("");
            let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into()).collect();
            if parts.last().is_some_and(|p| p == "mod" || p == "lib") {
                parts.pop();
            }
            let text = std::fs::read_to_string(&file).unwrap();
            // Tests may use any layer: only the code before the first test module counts.
            // Comments (doc links among them) name modules without using them.
            let code = text
                .split("#[cfg(test)]")
                .next()
                .unwrap()
                .lines()
                .map(|l| l.split("//").next().unwrap())
                .collect::<Vec<_>>()
                .join("\n");
            Module {
                path: parts.join("::"),
                code,
            }
        })
        .collect()
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            collect(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The modules of the crate that `code` names through `crate::` (`crate::math::mpc::X` and
/// `use crate::math::{mpc, lmi}` alike), as far as they are known modules.
fn imports(code: &str, known: &BTreeSet<String>) -> BTreeSet<String> {
    imports_resolving(code, known, &BTreeMap::new())
}

/// The same, with `items`: the module that defines each name a path may start with (a name the
/// crate's root re-exports, `crate::Limits`, is a use of its module).
fn imports_resolving(
    code: &str,
    known: &BTreeSet<String>,
    items: &BTreeMap<String, String>,
) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        // The path up to the first character that cannot continue it, braces expanded one level.
        let end = rest
            .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
            .unwrap_or(rest.len());
        let head = rest[..end].trim_end_matches(':');
        let mut paths = vec![head.to_string()];
        if rest[end..].starts_with('{') {
            let close = rest[end..].find('}').map_or(rest.len(), |j| end + j);
            paths = rest[end + 1..close]
                .split(',')
                .map(|p| {
                    let first = p.trim().split("::").next().unwrap_or("");
                    if head.is_empty() {
                        first.to_string()
                    } else {
                        format!("{head}::{first}")
                    }
                })
                .collect();
        }
        for p in paths {
            // The longest known module the path starts with.
            let segs: Vec<&str> = p.split("::").collect();
            if let Some(m) = (1..=segs.len())
                .rev()
                .map(|n| segs[..n].join("::"))
                .find(|m| known.contains(m))
                .or_else(|| items.get(segs[0]).cloned())
            {
                out.insert(m);
            }
        }
    }
    out
}

/// The layer of a module (`None` for the root's shared vocabulary).
fn layer(path: &str) -> Option<usize> {
    let top = path.split("::").next().unwrap();
    LAYERS.iter().position(|l| *l == top)
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let mods = modules();
    let known: BTreeSet<String> = mods.iter().map(|m| m.path.clone()).collect();
    mods.iter()
        .map(|m| {
            let mut deps = imports(&m.absolute_code(), &known);
            deps.remove(&m.path);
            // A layer's mod.rs declares its modules; that is not a use.
            if LAYERS.contains(&m.path.as_str()) || m.path.is_empty() {
                deps.clear();
            }
            (m.path.clone(), deps)
        })
        .collect()
}

#[test]
fn no_module_imports_a_layer_below_its_own() {
    let g = graph();
    assert!(
        g.contains_key("math::mpc") && g.contains_key("io::scenario"),
        "{g:?}"
    );
    let mut wrong = Vec::new();
    for (m, deps) in &g {
        for d in deps {
            if let (Some(a), Some(b)) = (layer(m), layer(d)) {
                if b > a {
                    wrong.push(format!(
                        "{m} imports {d} ({} is below {})",
                        LAYERS[b], LAYERS[a]
                    ));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn no_two_modules_import_each_other() {
    let found = circles(&graph());
    assert!(found.is_empty(), "{}", found.join("\n"));
}

/// The names each module defines (`pub`, `pub(crate)`, `pub(super)` items), by name.
fn items_of(mods: &[Module]) -> BTreeMap<String, String> {
    let mut items = BTreeMap::new();
    for m in mods {
        for line in m.code.lines() {
            let words: Vec<&str> = line.split_whitespace().collect();
            let Some(k) = words.iter().position(|w| {
                matches!(
                    *w,
                    "fn" | "struct" | "enum" | "const" | "type" | "static" | "trait"
                )
            }) else {
                continue;
            };
            if !words.first().is_some_and(|w| w.starts_with("pub")) {
                continue;
            }
            if let Some(name) = words.get(k + 1) {
                let name: String = name
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                items.entry(name).or_insert_with(|| m.path.clone());
            }
        }
    }
    items
}

/// The circles of a module graph, each by its members.
fn circles(g: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    fn visit<'a>(
        m: &'a str,
        g: &'a BTreeMap<String, BTreeSet<String>>,
        stack: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
        out: &mut Vec<String>,
    ) {
        if let Some(i) = stack.iter().position(|s| *s == m) {
            out.push(stack[i..].join(" -> ") + " -> " + m);
            return;
        }
        if !done.insert(m) {
            return;
        }
        stack.push(m);
        for d in g.get(m).into_iter().flatten() {
            visit(d, g, stack, done, out);
        }
        stack.pop();
    }
    let mut out = Vec::new();
    let mut done = BTreeSet::new();
    for m in g.keys() {
        visit(m, g, &mut Vec::new(), &mut done, &mut out);
    }
    out
}

#[test]
fn no_two_modules_of_the_distributed_wing_import_each_other() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for krate in ["wire", "bridge", "launch"] {
        let mods = modules_of(&root.join(krate).join("src"));
        let known: BTreeSet<String> = mods.iter().map(|m| m.path.clone()).collect();
        let items = items_of(&mods);
        let g: BTreeMap<String, BTreeSet<String>> = mods
            .iter()
            .filter(|m| !m.path.is_empty())
            .map(|m| {
                let mut deps = imports_resolving(&m.absolute_code(), &known, &items);
                // A module's own parent declares it (and its `mod.rs` its children): not a use.
                deps.retain(|d| {
                    !d.is_empty() && d != &m.path && !m.path.starts_with(&format!("{d}::"))
                });
                (m.path.clone(), deps)
            })
            .collect();
        assert!(
            g.len() >= 8 && g.values().map(BTreeSet::len).sum::<usize>() >= 10,
            "{krate}: {g:?}"
        );
        let found = circles(&g);
        assert!(found.is_empty(), "{krate}: {}", found.join("\n"));
    }
}

#[test]
fn the_reader_finds_what_a_module_names() {
    let known: BTreeSet<String> = ["math", "math::mpc", "math::lmi", "io", "io::scenario"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let code = "use crate::math::{mpc::Theorem, lmi};\nfn f() { crate::io::scenario::load(); }";
    let got = imports(code, &known);
    let want: BTreeSet<String> = ["math::mpc", "math::lmi", "io::scenario"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(got, want);
}
