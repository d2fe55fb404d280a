//! Every Rust block of the README and `docs/` compiles: a ```` ```rust ```` block is a doctest of
//! the crate that includes its page (`#[doc = include_str!(...)]`), and a block that cannot be
//! one (firmware with `#[entry]`, a piece of a larger program) is marked
//! `<!-- excerpt: PATH -->` and must appear verbatim in that file, which the build compiles.

use std::fs;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The pages a user reads: the README, each crate's README, and `docs/`.
fn pages() -> Vec<PathBuf> {
    let root = root();
    let mut pages: Vec<PathBuf> = ["README.md", "pastel-stl/README.md", "pastel-rt/README.md"]
        .iter()
        .chain(&["pastel-export/README.md"])
        .map(|p| root.join(p))
        .collect();
    let mut docs: Vec<PathBuf> = fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// A fenced block: its info string, its text, the line it opens on, and the line above it.
struct Block {
    info: String,
    text: String,
    line: usize,
    above: String,
}

fn blocks(page: &str) -> Vec<Block> {
    let lines: Vec<&str> = page.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let Some(info) = lines[i].strip_prefix("```") else {
            i += 1;
            continue;
        };
        let open = i;
        i += 1;
        let start = i;
        while i < lines.len() && !lines[i].starts_with("```") {
            i += 1;
        }
        out.push(Block {
            info: info.trim().to_owned(),
            text: lines[start..i.min(lines.len())].join("\n"),
            line: open + 1,
            above: open
                .checked_sub(1)
                .map_or(String::new(), |a| lines[a].to_owned()),
        });
        i += 1;
    }
    out
}

/// The pages the crates include as doctests, by path from the repository root.
fn doctested() -> Vec<PathBuf> {
    let root = root();
    let mut found = Vec::new();
    for lib in [
        "src/lib.rs",
        "pastel-stl/src/lib.rs",
        "pastel-rt/src/lib.rs",
        "pastel-export/src/lib.rs",
    ] {
        let path = root.join(lib);
        let text = fs::read_to_string(&path).unwrap();
        let mut at = 0;
        while let Some(i) = text[at..].find("include_str!(\"") {
            let start = at + i + "include_str!(\"".len();
            let end = start + text[start..].find('"').unwrap();
            let included = &text[start..end];
            if included.ends_with(".md") {
                let page = path.parent().unwrap().join(included);
                found.push(page.canonicalize().unwrap());
            }
            at = end;
        }
    }
    found
}

fn name(page: &Path) -> String {
    page.strip_prefix(root()).unwrap().display().to_string()
}

#[test]
fn every_rust_block_is_a_doctest_or_a_verbatim_excerpt_of_compiled_code() {
    let doctested = doctested();
    let mut rust_pages = 0;
    let mut excerpts = 0;
    for page in pages() {
        let text = fs::read_to_string(&page).unwrap();
        let mut plain = false;
        for block in blocks(&text) {
            let rust = block.info == "rust" || block.info.starts_with("rust,");
            if !rust {
                continue;
            }
            if !block.info.contains("ignore") {
                plain = true;
                continue;
            }
            let source = block
                .above
                .trim()
                .strip_prefix("<!-- excerpt: ")
                .and_then(|s| s.strip_suffix(" -->"))
                .unwrap_or_else(|| {
                    panic!(
                        "{}:{}: a `rust,ignore` block compiles nowhere: make it a doctest, or \
                         mark it <!-- excerpt: PATH --> and copy it from PATH",
                        name(&page),
                        block.line
                    )
                });
            let code = fs::read_to_string(root().join(source))
                .unwrap_or_else(|e| panic!("{}:{}: {source}: {e}", name(&page), block.line));
            assert!(
                code.contains(&block.text),
                "{}:{}: the block is no longer a verbatim excerpt of {source}",
                name(&page),
                block.line
            );
            excerpts += 1;
        }
        if plain {
            rust_pages += 1;
            assert!(
                doctested.contains(&page.canonicalize().unwrap()),
                "{} has Rust blocks but no crate includes it as a doctest",
                name(&page)
            );
        }
    }
    // The README's firmware loop and docs/mcu.md's firmware are excerpts; the rest doctests.
    assert!(excerpts >= 2, "{excerpts} excerpts");
    assert!(rust_pages >= 8, "{rust_pages} pages with doctests");
}

#[test]
fn the_block_reader_sees_info_strings_text_and_the_marker() {
    let page = "intro\n<!-- excerpt: a.rs -->\n```rust,ignore\nfn a() {}\n```\n```sh\nls\n```\n";
    let found = blocks(page);
    assert_eq!(found.len(), 2);
    assert_eq!(found[0].info, "rust,ignore");
    assert_eq!(found[0].text, "fn a() {}");
    assert_eq!(found[0].above, "<!-- excerpt: a.rs -->");
    assert_eq!(found[0].line, 3);
    assert_eq!(found[1].info, "sh");
}
