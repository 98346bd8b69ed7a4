//! docs/format.md is generated from schema/: fails when stale.
//! Regenerate with `cargo run --release -- schema --markdown > docs/format.md`.

#[test]
fn format_doc_is_current() {
    let want = rangebody::schema::Schema::get().markdown();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/format.md");
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == want,
        "docs/format.md is stale: run `cargo run --release -- schema --markdown > docs/format.md`"
    );
}

#[test]
fn schema_parses_and_names_units_everywhere() {
    let s = rangebody::schema::Schema::get();
    assert!(!s.groups.is_empty());
    for g in &s.groups {
        for d in &g.datasets {
            assert!(!d.units.is_empty(), "{}/{} has no units", g.path, d.name);
        }
        assert!(g
            .attributes
            .iter()
            .any(|a| a.name == "kind" && a.value.as_deref() == Some(g.kind.as_str())));
    }
}
