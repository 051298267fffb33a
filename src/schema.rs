//! A JSON Schema (draft 2020-12) of procedure files, generated from the skill
//! manifests, so that a YAML editor completes skill names and parameters and
//! flags a quantity without its unit while typing.

use std::path::{Path, PathBuf};

use serde_json::{Value as Json, json};
use sonotree_engine::load::{SubtreeInfo, declared_subtrees};
use sonotree_engine::skill::{Manifest, ParamKind, Registry};
use sonotree_engine::units::unit_symbols;

const PARAM_REF: &str = "^\\$[A-Za-z_][A-Za-z0-9_]*$";
/// `90 % of $contact_force`, `0.5 of $depth`: a fraction of a parameter.
const FRACTION_REF: &str = "^\\s*[0-9]*\\.?[0-9]+\\s*%?\\s+of\\s+\\$[A-Za-z_][A-Za-z0-9_]*\\s*$";

/// The subtrees of the schema: those each of `files` declares or includes
/// (a file an editor opens, wherever it is), then those declared in the
/// files under `dir` (recursively), each file read as the loader reads its
/// `include:` and `subtrees:` (see [`declared_subtrees`]), by name, the first
/// declaration of a name kept. Err when one of `files` cannot be read or is
/// not YAML; a file under `dir` that is not is left out (`sonotree check` is
/// where it gets its diagnostics).
pub fn schema_subtrees<W>(files: &[PathBuf], dir: &Path, reg: &Registry<W>) -> Result<Vec<SubtreeInfo>, String> {
    let mut out: Vec<SubtreeInfo> = vec![];
    let mut add = |subtrees: Vec<SubtreeInfo>| {
        for t in subtrees {
            if !out.iter().any(|o| o.name == t.name) {
                out.push(t);
            }
        }
    };
    for f in files {
        add(declared_subtrees(f, reg).map_err(|d| d.to_string())?);
    }
    for f in yaml_files_under(dir) {
        if let Ok(subtrees) = declared_subtrees(&f, reg) {
            add(subtrees);
        }
    }
    Ok(out)
}

/// The .yaml and .yml files under `dir`, recursively, sorted; none when it does not exist.
fn yaml_files_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = vec![];
    let mut dirs = vec![dir.to_path_buf()];
    while let Some(d) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "yaml" || x == "yml") {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

fn unit_alternation() -> String {
    let mut units: Vec<String> = unit_symbols().map(regex_escape).collect();
    units.sort_by_key(|u| std::cmp::Reverse(u.len()));
    units.join("|")
}

/// Escapes the characters that are syntax in an ECMA-262 regular expression
/// (what JSON Schema's `pattern` is, compiled by ajv with the `u` flag),
/// and only those: there, an escape of any other character (`\%`) is an
/// error, and the editors' validator refuses the whole schema.
fn regex_escape(s: &str) -> String {
    s.chars().map(|c| if "^$\\.*+?()[]{}|/".contains(c) { format!("\\{c}") } else { c.to_string() }).collect()
}

fn param_schema(kind: &ParamKind, doc: &str, default: Option<&str>) -> Json {
    let reference = json!({ "type": "string", "pattern": PARAM_REF });
    let fraction = json!({ "type": "string", "pattern": FRACTION_REF });
    let mut s = match kind {
        ParamKind::Quantity(d) if d.is_none() => json!({ "anyOf": [{ "type": "number" }, reference, fraction] }),
        ParamKind::Quantity(d) => json!({
            "anyOf": [{ "$ref": "#/$defs/quantity" }, reference, fraction],
            "description": format!("a {} in {} (or another unit of that kind)", d.name(), d.preferred_unit()),
        }),
        ParamKind::Count => json!({ "anyOf": [{ "type": "integer", "minimum": 0 }, reference] }),
        ParamKind::Bool => json!({ "anyOf": [{ "type": "boolean" }, reference] }),
        ParamKind::Choice(o) => json!({ "anyOf": [{ "enum": o }, reference] }),
        ParamKind::Text => json!({ "type": ["string", "number", "boolean"] }),
        ParamKind::File => {
            json!({ "anyOf": [{ "type": "string" }, reference], "description": "a file's path, relative to the procedure" })
        }
    };
    if let Some(obj) = s.as_object_mut() {
        let d =
            obj.get("description").and_then(Json::as_str).map(|u| format!("{doc} ({u})")).unwrap_or(doc.to_string());
        obj.insert("description".into(), json!(d));
        if let Some(def) = default {
            obj.insert("default".into(), json!(def));
        }
    }
    s
}

fn one_key(name: &str, body: Json) -> Json {
    json!({ "type": "object", "properties": { name: body }, "required": [name], "additionalProperties": false })
}

pub fn procedure_schema(manifests: &[Manifest], subtrees: &[SubtreeInfo]) -> String {
    let node = json!({ "$ref": "#/$defs/node" });
    let list = json!({ "type": "array", "items": node, "minItems": 1 });
    let mut alternatives = vec![];
    for k in ["sequence", "reactive_sequence", "fallback", "reactive_fallback"] {
        alternatives.push(one_key(k, list.clone()));
    }
    let count = json!({ "anyOf": [{ "type": "integer", "minimum": 1 }, { "type": "string", "pattern": PARAM_REF }] });
    let duration = json!({ "anyOf": [{ "$ref": "#/$defs/quantity" }, { "type": "string", "pattern": PARAM_REF }] });
    let obj = |props: Json, required: &[&str]| json!({ "type": "object", "properties": props, "required": required, "additionalProperties": false });
    alternatives
        .push(one_key("parallel", obj(json!({ "success": count, "failure": count, "children": list }), &["children"])));
    for k in ["retry", "repeat"] {
        alternatives.push(one_key(k, obj(json!({ "times": count, "do": node }), &["times", "do"])));
    }
    alternatives.push(one_key(
        "repeat_until",
        obj(json!({ "condition": node, "do": node, "max": count }), &["condition", "do"]),
    ));
    alternatives.push(one_key("timeout", obj(json!({ "after": duration, "do": node }), &["after", "do"])));
    for k in ["invert", "force_success", "force_failure", "run_once"] {
        alternatives.push(one_key(k, json!({ "anyOf": [node, obj(json!({ "do": node }), &["do"])] })));
    }
    let hazard = json!({
        "anyOf": [{ "type": "string" }, { "type": "array", "items": { "type": "string" }, "minItems": 1 }],
        "description": "The hazards of the site's register (config/hazards.yaml) the guard controls, e.g. H-FORCE-01",
    });
    alternatives.push(one_key(
        "guard",
        obj(
            json!({ "name": { "type": "string" }, "while": node, "do": node, "on_violation": node, "then": { "enum": ["retry", "fail"] }, "max_retries": count, "hazard": hazard }),
            &["while", "do"],
        ),
    ));
    alternatives.push(one_key("finally", obj(json!({ "do": node, "cleanup": node }), &["do", "cleanup"])));
    for m in manifests {
        let body = match m.name {
            "check" => json!({ "type": "object", "properties": {
                "key": { "type": "string" },
                "at_least": { "$ref": "#/$defs/value" }, "at_most": { "$ref": "#/$defs/value" },
                "above": { "$ref": "#/$defs/value" }, "below": { "$ref": "#/$defs/value" } },
                "required": ["key"], "additionalProperties": false, "description": m.doc }),
            "set" => {
                json!({ "type": "object", "properties": { "key": { "type": "string" }, "value": { "$ref": "#/$defs/value" } },
                "required": ["key", "value"], "additionalProperties": false, "description": m.doc })
            }
            "wait" => {
                json!({ "anyOf": [duration, obj(json!({ "duration": duration }), &["duration"])], "description": m.doc })
            }
            "log" => {
                json!({ "anyOf": [{ "type": "string" }, obj(json!({ "message": { "type": "string" } }), &["message"])], "description": m.doc })
            }
            _ => {
                let mut props = serde_json::Map::new();
                for p in &m.params {
                    props.insert(p.name.into(), param_schema(&p.kind, p.doc, p.default));
                }
                let ports: serde_json::Map<String, Json> = m
                    .reads
                    .iter()
                    .chain(&m.writes)
                    .map(|p| (p.name.to_string(), json!({ "type": "string" })))
                    .collect();
                if !ports.is_empty() {
                    props.insert(
                        "ports".into(),
                        json!({ "type": "object", "properties": ports, "additionalProperties": false }),
                    );
                }
                let required: Vec<&str> = m.params.iter().filter(|p| p.required()).map(|p| p.name).collect();
                json!({ "type": ["object", "null"], "properties": props, "required": required, "additionalProperties": false, "description": m.doc })
            }
        };
        alternatives.push(one_key(m.name, body));
    }
    for t in subtrees.iter().filter(|t| !manifests.iter().any(|m| m.name == t.name)) {
        let props: serde_json::Map<String, Json> = t
            .params
            .iter()
            .map(|(name, default)| {
                let mut p = json!({ "$ref": "#/$defs/value" });
                if let Some(d) = default {
                    p = json!({ "$ref": "#/$defs/value", "default": d });
                }
                (name.clone(), p)
            })
            .collect();
        let required: Vec<&str> = t.params.iter().filter(|p| p.1.is_none()).map(|p| p.0.as_str()).collect();
        let doc = t.doc.clone().unwrap_or_else(|| format!("defined at {}", t.loc));
        let body = json!({ "type": ["object", "null"], "properties": props, "required": required,
            "additionalProperties": false, "description": format!("subtree: {doc}") });
        alternatives.push(one_key(&t.name, body));
    }
    // A node written as its bare name (`on_violation: hold`): only a skill or subtree with no
    // required parameter may be, so that a misspelt name is refused in this form too.
    let mut bare: Vec<&str> = manifests
        .iter()
        .filter(|m| !["check", "set", "wait", "log"].contains(&m.name) && !m.params.iter().any(|p| p.required()))
        .map(|m| m.name)
        .collect();
    bare.extend(
        subtrees
            .iter()
            .filter(|t| !manifests.iter().any(|m| m.name == t.name) && t.params.iter().all(|p| p.1.is_some()))
            .map(|t| t.name.as_str()),
    );
    alternatives
        .push(json!({ "enum": bare, "description": "a skill or subtree with no required parameters, by its name" }));
    let quantity_pattern = format!(
        "^\\s*[-+]?[0-9]*\\.?[0-9]+([eE][-+]?[0-9]+)?\\s*({})([*/]({})(\\^-?[0-9]+)?)*\\s*$",
        unit_alternation(),
        unit_alternation()
    );
    let schema = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "sonotree procedure or subtree library",
        "type": "object",
        "properties": {
            "procedure": { "type": "string", "description": "Name of the procedure" },
            "title": { "type": "string" },
            "version": { "type": ["integer", "string"] },
            "requires": { "type": "array", "items": { "type": "string" }, "description": "Driver capabilities: arm, probe, force, fsr, imu, ..." },
            "scenario": { "type": "string", "description": "Default scenario for `sonotree run`" },
            "include": { "anyOf": [{ "type": "string" }, { "type": "array", "items": { "type": "string" } }] },
            "params": { "type": "object", "additionalProperties": { "$ref": "#/$defs/value" } },
            "limits": { "type": "object", "additionalProperties": { "$ref": "#/$defs/quantity" }, "description": "May only tighten the site limits" },
            "guards": { "type": "array", "items": { "type": "object", "properties": { "on_violation": node, "name": { "type": "string" }, "hazard": hazard }, "minProperties": 1 } },
            "subtrees": { "type": "object", "additionalProperties": { "type": "object", "properties": {
                "doc": { "type": "string" }, "params": { "type": "object" }, "tree": node }, "required": ["tree"], "additionalProperties": false } },
            "tree": node,
        },
        // A procedure, or a library of shared subtrees (procedures/common/*.yaml). Each
        // required key is named under `properties` beside it (`true`: the root's
        // `properties` says what it is), as ajv's strictRequired asks.
        "oneOf": [
            { "properties": { "procedure": true, "tree": true }, "required": ["procedure", "tree"] },
            { "properties": { "subtrees": true }, "required": ["subtrees"], "propertyNames": { "enum": ["subtrees", "include"] } },
        ],
        "additionalProperties": false,
        "$defs": {
            "quantity": { "type": "string", "pattern": quantity_pattern, "description": "a number with its unit, e.g. 5 N, 200 mm, 2 deg/s" },
            "value": { "type": ["string", "number", "boolean"] },
            "node": { "anyOf": alternatives },
        }
    });
    serde_json::to_string_pretty(&schema).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}
