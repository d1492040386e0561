//! The layering of src/: every `crate::` path (and every `super::` that
//! climbs to the crate root) in a module's code names a module of a lower
//! layer of the table in src/lib.rs's doc comment, the one place the layers
//! are written. Comments, strings and `#[cfg(test)]` items are not code
//! for this purpose (unit tests may build their data from any layer).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The layer of every top-level module, from src/lib.rs's table rows
/// `//! | N | `a`, `b` | … |`.
fn layer_table(lib: &str) -> BTreeMap<String, usize> {
    let mut layers = BTreeMap::new();
    for line in lib.lines() {
        let cells: Vec<&str> = line.trim_start_matches("//!").split('|').collect();
        let Some(layer) = cells.get(1).and_then(|c| c.trim().parse::<usize>().ok()) else {
            continue;
        };
        for name in cells[2].split('`').skip(1).step_by(2) {
            let before = layers.insert(name.to_string(), layer);
            assert!(before.is_none(), "src/lib.rs: `{name}` is in two layers");
        }
    }
    layers
}

/// `source` with comments, string and char literals blanked (line breaks
/// kept), so that what remains is code.
fn code_only(source: &str) -> String {
    let b = source.as_bytes();
    let mut out = String::with_capacity(b.len());
    let mut i = 0;
    // Blank b[from..to], keeping line breaks.
    let blank = |out: &mut String, from: usize, to: usize| {
        out.extend(
            b[from..to]
                .iter()
                .map(|&c| if c == b'\n' { '\n' } else { ' ' }),
        );
    };
    while i < b.len() {
        let rest = &b[i..];
        if rest.starts_with(b"//") {
            let end = rest
                .iter()
                .position(|&c| c == b'\n')
                .map_or(b.len(), |n| i + n);
            blank(&mut out, i, end);
            i = end;
        } else if rest.starts_with(b"/*") {
            let (mut depth, mut j) = (1, i + 2);
            while j < b.len() && depth > 0 {
                if b[j..].starts_with(b"/*") {
                    depth += 1;
                    j += 2;
                } else if b[j..].starts_with(b"*/") {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            blank(&mut out, i, j);
            i = j;
        } else if let Some(hashes) = raw_string_start(rest) {
            // r#"…"#: ends at the quote followed by as many hashes.
            let close: Vec<u8> = std::iter::once(b'"').chain(vec![b'#'; hashes]).collect();
            let body = i + rest.iter().position(|&c| c == b'"').unwrap() + 1;
            let end = b[body..]
                .windows(close.len())
                .position(|w| w == close.as_slice())
                .map_or(b.len(), |n| body + n + close.len());
            blank(&mut out, i, end);
            i = end;
        } else if b[i] == b'"' {
            let mut j = i + 1;
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            let end = (j + 1).min(b.len());
            blank(&mut out, i, end);
            i = end;
        } else if b[i] == b'\'' && char_literal_len(rest).is_some() {
            let end = i + char_literal_len(rest).unwrap();
            blank(&mut out, i, end);
            i = end;
        } else {
            let len = source[i..].chars().next().unwrap().len_utf8();
            out.push_str(&source[i..i + len]);
            i += len;
        }
    }
    out
}

/// The number of `#` of a raw string literal starting here (`r"`, `r#"`, `br"`…).
fn raw_string_start(rest: &[u8]) -> Option<usize> {
    let after_r = match rest {
        [b'r', ..] => &rest[1..],
        [b'b', b'r', ..] => &rest[2..],
        _ => return None,
    };
    let hashes = after_r.iter().take_while(|&&c| c == b'#').count();
    (after_r.get(hashes) == Some(&b'"')).then_some(hashes)
}

/// The length of a char literal starting here ('x', '\n', '\u{..}'), or
/// None for a lifetime or label ('a).
fn char_literal_len(rest: &[u8]) -> Option<usize> {
    if rest.get(1) == Some(&b'\\') {
        return rest[2..].iter().position(|&c| c == b'\'').map(|n| n + 3);
    }
    let text = std::str::from_utf8(&rest[1..rest.len().min(6)])
        .unwrap_or_else(|e| std::str::from_utf8(&rest[1..1 + e.valid_up_to()]).unwrap());
    let c = text.chars().next()?;
    (text[c.len_utf8()..].starts_with('\'')).then(|| 2 + c.len_utf8())
}

/// `code` without the items marked `#[cfg(test)]` (through the end of the
/// item's braces, or its `;`).
fn without_test_items(code: &str) -> String {
    let mut out = String::new();
    let mut rest = code;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let item = &rest[at..];
        let mut depth = 0usize;
        let mut end = item.len();
        for (i, c) in item.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = i + 1;
                        break;
                    }
                }
                ';' if depth == 0 => {
                    end = i + 1;
                    break;
                }
                _ => {}
            }
        }
        // Keep the line count, for the line numbers of what follows.
        out.extend(item[..end].chars().filter(|&c| c == '\n'));
        rest = &item[end..];
    }
    out.push_str(rest);
    out
}

/// The names at the crate root that `code` uses, with the line: every
/// `crate::a` and `crate::{a, b::c}`, and `super::…::a` where the supers
/// climb from `module` (its path below the crate) to the crate root. A
/// name followed by `!` is an exported macro's.
fn named_modules(code: &str, module: &[String]) -> Vec<(usize, String)> {
    let ident = |s: &str| -> String {
        let s = s.trim_start();
        let name: String = s
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        if s[name.len()..].starts_with('!') {
            name + "!"
        } else {
            name
        }
    };
    let line_of = |at: usize| code[..at].matches('\n').count() + 1;
    let mut found = Vec::new();
    let mut from = 0;
    while let Some(k) = code[from..].find("::") {
        let at = from + k;
        from = at + 2;
        let before = &code[..at];
        let word_start = before
            .rfind(|c: char| !(c.is_alphanumeric() || c == '_'))
            .map_or(0, |i| i + 1);
        let after = &code[at + 2..];
        match &before[word_start..] {
            "crate" => match after.trim_start().strip_prefix('{') {
                // crate::{a, b::{c, d}, e}: the first name of each entry.
                Some(group) => {
                    let mut depth = 0;
                    let mut entry = String::new();
                    for c in group.chars() {
                        match c {
                            '{' => depth += 1,
                            '}' if depth == 0 => break,
                            '}' => depth -= 1,
                            ',' if depth == 0 => {
                                found.push((line_of(at), ident(&entry)));
                                entry.clear();
                            }
                            c if depth == 0 => entry.push(c),
                            _ => {}
                        }
                    }
                    found.push((line_of(at), ident(&entry)));
                }
                None => found.push((line_of(at), ident(after))),
            },
            // A chain of supers, counted from its first.
            "super" if !before[..word_start].ends_with("::") => {
                let mut supers = 1;
                let mut tail = after;
                while let Some(t) = tail.strip_prefix("super::") {
                    supers += 1;
                    tail = t;
                }
                if supers >= module.len() {
                    found.push((line_of(at), ident(tail)));
                }
            }
            _ => {}
        }
    }
    found.retain(|(_, name)| !name.is_empty() && name != "self");
    found
}

/// Every .rs file below `dir`.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// A file's module path below the crate: src/a/b.rs → [a, b], src/a/mod.rs → [a].
fn module_path(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

/// The violations of `layers` in the crate at `src`: each as
/// "file:line: a (layer 2) uses b (layer 5)".
fn violations(src: &Path, layers: &BTreeMap<String, usize>) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    // Exported macros live at the crate root: each belongs to the module
    // that defines it.
    let mut homes = BTreeMap::new();
    for file in &files {
        let code = without_test_items(&code_only(&std::fs::read_to_string(file).unwrap()));
        for part in code.split("#[macro_export]").skip(1) {
            if let Some(rest) = part.trim_start().strip_prefix("macro_rules!") {
                let name: String = rest
                    .trim_start()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                homes.insert(name + "!", module_path(src, file)[0].clone());
            }
        }
    }
    let mut out = Vec::new();
    for file in files {
        let module = module_path(src, &file);
        if module == ["lib"] || module == ["main"] || module.first().is_some_and(|m| m == "bin") {
            continue; // the crate root and the binaries
        }
        let shown = file
            .strip_prefix(src.parent().unwrap())
            .unwrap()
            .display()
            .to_string();
        let Some(&own) = layers.get(&module[0]) else {
            out.push(format!(
                "{shown}: module `{}` has no layer in src/lib.rs's table",
                module[0]
            ));
            continue;
        };
        let code = without_test_items(&code_only(&std::fs::read_to_string(&file).unwrap()));
        for (line, name) in named_modules(&code, &module) {
            let used = homes.get(&name).cloned().unwrap_or(name);
            if used == module[0] {
                continue;
            }
            match layers.get(&used) {
                Some(&theirs) if theirs < own => {}
                Some(&theirs) => out.push(format!(
                    "{shown}:{line}: `{}` (layer {own}) uses `{used}` (layer {theirs})",
                    module[0]
                )),
                None => out.push(format!(
                    "{shown}:{line}: `{used}` has no layer in src/lib.rs's table"
                )),
            }
        }
    }
    out
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

#[test]
fn no_module_imports_from_its_own_layer_or_above() {
    let lib = std::fs::read_to_string(src().join("lib.rs")).unwrap();
    let layers = layer_table(&lib);
    // The table and the crate's modules are the same list.
    let declared: Vec<String> = code_only(&lib)
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod "))
        .map(|m| m.trim_end_matches(';').to_string())
        .collect();
    let mut tabled: Vec<&String> = layers.keys().collect();
    let mut sorted = declared.iter().collect::<Vec<_>>();
    sorted.sort();
    tabled.sort();
    assert_eq!(
        tabled, sorted,
        "src/lib.rs: the layer table and the `pub mod`s differ"
    );
    let found = violations(&src(), &layers);
    assert!(
        found.is_empty(),
        "imports against the layers:\n{}",
        found.join("\n")
    );
}

/// The checker itself: it sees an upward import in each form a module can
/// write one (an exported macro counting as its module's), and nothing in
/// comments, strings or unit tests.
#[test]
fn the_checker_sees_every_form_of_an_upward_import() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    std::fs::create_dir_all(src.join("low")).unwrap();
    let layers: BTreeMap<String, usize> = [
        ("low".to_string(), 0),
        ("high".to_string(), 1),
        ("top".to_string(), 2),
    ]
    .into();
    let clean = "// crate::high::x in a comment\n\
                 /* crate::top */ const S: &str = \"crate::high::y\";\n\
                 const R: &str = r#\"crate::top\"#;\n\
                 fn f<'a>(x: &'a str) -> char { '{' }\n\
                 #[cfg(test)]\nmod tests { use crate::top::z; }\n";
    std::fs::write(src.join("low/mod.rs"), clean).unwrap();
    std::fs::write(
        src.join("high.rs"),
        "use crate::low::a;\n#[macro_export]\nmacro_rules! shout { () => {} }\nfn f() { crate::shout!(); }\n",
    )
    .unwrap();
    assert_eq!(violations(&src, &layers), Vec::<String>::new());

    for (text, used) in [
        ("use crate::high::a;\n", "high"),
        ("use crate::{low::a, top::b};\n", "top"),
        ("use crate::{\n    high::{a, b},\n};\n", "high"),
        ("fn f() { crate::top::g() }\n", "top"),
        ("use super::super::high::a;\n", "high"),
        ("fn f() { crate::shout!() }\n", "high"),
    ] {
        std::fs::write(src.join("low/deep.rs"), text).unwrap();
        let v = violations(&src, &layers);
        assert!(
            v.len() == 1 && v[0].contains(&format!("uses `{used}`")),
            "{text:?}: {v:?}"
        );
    }
    std::fs::write(src.join("low/deep.rs"), "use crate::nowhere::a;\n").unwrap();
    assert!(violations(&src, &layers)[0].contains("`nowhere` has no layer"));
}

/// The command line is `cli`'s alone: no other module of the library
/// names clap (in code; comments and strings do not count), so the
/// algorithms and types can be used without it.
#[test]
fn only_the_command_line_knows_clap() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    files.sort();
    let mut checked = 0;
    let mut found = Vec::new();
    for file in &files {
        let module = module_path(&src(), file);
        if module.first().is_some_and(|m| m == "cli" || m == "main") {
            continue;
        }
        checked += 1;
        let code = code_only(&std::fs::read_to_string(file).unwrap());
        for (i, line) in code.lines().enumerate() {
            if line.contains("clap::") || line.contains("use clap") {
                found.push(format!("{}:{}: {}", file.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(checked > 50, "only {checked} files read");
    assert!(
        found.is_empty(),
        "clap outside src/cli:\n{}",
        found.join("\n")
    );
}
