//! The documentation holds together: the README is a front door of at most 250 lines whose
//! links resolve; every page of the book's SUMMARY exists, and every page is in it; every
//! `{{#include}}` of a page resolves.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

/// The targets of the Markdown links `](target)` in `text`, without anchors and URLs.
fn links(text: &str) -> Vec<String> {
    text.split("](")
        .skip(1)
        .filter_map(|s| s.split(')').next())
        .map(|t| t.split('#').next().unwrap().to_owned())
        .filter(|t| !t.is_empty() && !t.contains("://"))
        .collect()
}

#[test]
fn the_readme_is_a_front_door_whose_links_resolve() {
    let text = std::fs::read_to_string(root().join("README.md")).unwrap();
    let n = text.lines().count();
    assert!(n <= 250, "README.md has {n} lines");
    for l in links(&text) {
        assert!(
            root().join(&l).exists(),
            "README.md links to {l}, which is not there"
        );
    }
}

#[test]
fn every_page_of_the_book_is_in_its_summary_and_exists() {
    let src = root().join("docs/src");
    let summary = std::fs::read_to_string(src.join("SUMMARY.md")).unwrap();
    let listed: Vec<String> = links(&summary);
    for l in &listed {
        assert!(
            src.join(l).exists(),
            "SUMMARY.md lists {l}, which is not there"
        );
    }
    let mut pages = Vec::new();
    let mut dirs = vec![src.clone()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                // Included tables are parts of pages, not pages.
                if p.file_name().unwrap() != "tables" {
                    dirs.push(p);
                }
            } else if p.extension().is_some_and(|x| x == "md") {
                pages.push(p);
            }
        }
    }
    for p in &pages {
        let rel = p.strip_prefix(&src).unwrap().to_string_lossy().into_owned();
        if rel != "SUMMARY.md" {
            assert!(listed.contains(&rel), "{rel} is not in SUMMARY.md");
        }
        let text = std::fs::read_to_string(p).unwrap();
        for inc in text.split("{{#include ").skip(1) {
            let target = inc.split("}}").next().unwrap().trim();
            let file = p.parent().unwrap().join(target.split(':').next().unwrap());
            assert!(file.exists(), "{rel} includes {target}, which is not there");
        }
        for l in links(&text) {
            assert!(
                p.parent().unwrap().join(&l).exists(),
                "{rel} links to {l}, which is not there"
            );
        }
    }
}
