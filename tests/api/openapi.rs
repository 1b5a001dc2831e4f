//! `openapi.yaml` and the router describe the same routes.

use std::collections::BTreeSet;

/// `(METHOD, path)` pairs under `paths:`; the file keeps paths at two
/// spaces of indentation and methods at four, which this reader relies on.
fn documented() -> BTreeSet<(String, String)> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml"))
        .expect("openapi.yaml");
    let mut out = BTreeSet::new();
    let mut in_paths = false;
    let mut path = None::<String>;
    for line in text.lines() {
        if !line.starts_with(' ') && !line.is_empty() {
            in_paths = line.trim_end() == "paths:";
            continue;
        }
        if !in_paths {
            continue;
        }
        if let Some(p) = line.strip_prefix("  /") {
            path = Some(format!("/{}", p.trim_end().trim_end_matches(':')));
        } else if let Some(m) = line.strip_prefix("    ") {
            let m = m.trim_end().trim_end_matches(':');
            if ["get", "put", "post", "delete", "patch"].contains(&m) {
                out.insert((
                    m.to_ascii_uppercase(),
                    path.clone().expect("method before path"),
                ));
            }
        }
    }
    out
}

#[test]
fn every_route_is_in_openapi_yaml_and_every_documented_route_exists() {
    let served: BTreeSet<(String, String)> = motiondb::service::routes()
        .into_iter()
        .map(|(m, p)| (m.to_owned(), p.to_owned()))
        .collect();
    let documented = documented();
    let undocumented: Vec<_> = served.difference(&documented).collect();
    let missing: Vec<_> = documented.difference(&served).collect();
    assert!(
        undocumented.is_empty(),
        "routes missing from openapi.yaml: {undocumented:?}"
    );
    assert!(
        missing.is_empty(),
        "openapi.yaml documents routes the server lacks: {missing:?}"
    );
    assert!(served.len() >= 10);
}
