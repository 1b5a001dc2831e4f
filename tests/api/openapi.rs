//! `openapi.yaml` and the router describe the same routes.

use std::collections::BTreeSet;

use yaml_rust2::{Yaml, YamlLoader};

/// `openapi.yaml`, parsed: a file that is not valid YAML fails here
/// (clients and contract tools read it with a YAML parser).
fn spec() -> Yaml {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml"))
        .expect("openapi.yaml");
    let mut docs = YamlLoader::load_from_str(&text).expect("openapi.yaml is valid YAML");
    assert_eq!(docs.len(), 1, "one YAML document");
    docs.remove(0)
}

fn keys(map: &Yaml) -> BTreeSet<String> {
    map.as_hash()
        .expect("a mapping")
        .keys()
        .map(|k| k.as_str().expect("string keys").to_owned())
        .collect()
}

/// `(METHOD, path)` pairs under `paths:`.
fn documented() -> BTreeSet<(String, String)> {
    let spec = spec();
    let mut out = BTreeSet::new();
    for path in keys(&spec["paths"]) {
        for m in keys(&spec["paths"][path.as_str()]) {
            if ["get", "put", "post", "delete", "patch"].contains(&m.as_str()) {
                out.insert((m.to_ascii_uppercase(), path.clone()));
            }
        }
    }
    out
}

/// The feature settings' schema names exactly the fields the server reads
/// (it refuses unknown ones, and so does the schema).
#[test]
fn the_feature_settings_schema_lists_every_feature_option() {
    let spec = spec();
    let schema = &spec["components"]["schemas"]["FeatureSettings"];
    assert_eq!(schema["additionalProperties"].as_bool(), Some(false));
    let documented = keys(&schema["properties"]);
    let json = serde_json::to_value(motiondb::core::features::FeatureParams::canonical()).unwrap();
    let fields: BTreeSet<String> = json.as_object().unwrap().keys().cloned().collect();
    assert_eq!(documented, fields);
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
