//! The parts of the OpenAPI contract that no single handler owns.
//!
//! [`complete`] runs on the finished document (from [`super::openapi::finish_document`])
//! and adds what the middleware and the extractors answer for *every* route, so a
//! handler cannot forget it and the document says exactly what a client can get:
//!
//! - every operation: 408 (the request timeout layer, `server.request_timeout_secs`);
//! - an operation with a request body: 400 (malformed JSON), 413 (over
//!   `server.body_limit_bytes`), 415 (wrong `Content-Type`) and 422 (the JSON does not
//!   fit the schema: wrong type, unknown or missing field — [`super::json`]);
//! - an operation with parameters: 400 (a query string or path segment that cannot be
//!   decoded into the parameter's type: axum's `Query`/`Path` rejections, normalised
//!   into the error shape by `normalize_errors`) and, with a query, 422 (a value of the
//!   right type out of its range, checked by the handler);
//! - an operation with path parameters: 404 (every path parameter names a resource);
//!
//! each with the [`super::ErrorBody`] schema. It also adds **links** (OpenAPI 3.1
//! `links`) from every 201/202 answer of a `POST` to the `GET`s that read what it
//! created: a response with `id` links to every `GET` at `<post path>/{id}…` (path
//! parameters the POST shares are passed on as `$request.path.<name>`), one with
//! `job_id` (or a job's own answer: `JobStarted`, `ConditionsStarted`,
//! `BuildStarted`) to `GET /api/v1/jobs/{id}`, one with `ids` (episodes, uploads) to
//! `GET /api/v1/trajectories/{id}` with the first id.

use serde_json::{Map, Value, json};

/// Adds the shared error answers and the POST → GET links (see the module docs).
pub fn complete(doc: &mut Value) {
    let error = |description: &str| {
        json!({
            "description": description,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}
        })
    };
    let gets = get_operations(doc);
    let schemas = doc
        .pointer("/components/schemas")
        .cloned()
        .unwrap_or(Value::Null);
    let Some(paths) = doc.get_mut("paths").and_then(Value::as_object_mut) else {
        return;
    };
    for (path, item) in paths.iter_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for (method, op) in item.iter_mut() {
            if !matches!(method.as_str(), "get" | "post" | "put" | "patch" | "delete") {
                continue;
            }
            let Some(op) = op.as_object_mut() else {
                continue;
            };
            let has_body = op.contains_key("requestBody");
            let params: Vec<(String, String)> = op
                .get("parameters")
                .and_then(Value::as_array)
                .map(|ps| {
                    ps.iter()
                        .filter_map(|p| {
                            Some((
                                p.get("in")?.as_str()?.to_string(),
                                p.get("name")?.as_str()?.to_string(),
                            ))
                        })
                        .collect()
                })
                .unwrap_or_default();
            let has_query = params.iter().any(|(at, _)| at == "query");
            let has_path = params.iter().any(|(at, _)| at == "path");
            let responses = op.entry("responses").or_insert_with(|| json!({}));
            let Some(r) = responses.as_object_mut() else {
                continue;
            };
            let mut add = |code: &str, description: &str| {
                r.entry(code).or_insert_with(|| error(description));
            };
            add(
                "408",
                "The request took longer than `server.request_timeout_secs`",
            );
            if has_body {
                add("400", "Malformed JSON body");
                add("413", "Body larger than `server.body_limit_bytes`");
                add(
                    "415",
                    "Missing or unsupported `Content-Type` (send `application/json`)",
                );
                add(
                    "422",
                    "The body does not fit the schema or its values are out of range (`details.field` names the field)",
                );
            }
            if has_query || has_path {
                add(
                    "400",
                    "A parameter that cannot be decoded into its type (or an unknown query parameter)",
                );
            }
            if has_query {
                add(
                    "422",
                    "A query parameter out of its range (`details.field` names it)",
                );
            }
            if has_path {
                add("404", "No such resource");
            }
            if method == "post" {
                add_links(path, r, &params, &gets, &schemas);
            }
        }
    }
}

/// `(path, operationId, path parameter names)` of every GET.
fn get_operations(doc: &Value) -> Vec<(String, String, Vec<String>)> {
    let mut out = Vec::new();
    let Some(paths) = doc.get("paths").and_then(Value::as_object) else {
        return out;
    };
    for (path, item) in paths {
        let Some(id) = item.pointer("/get/operationId").and_then(Value::as_str) else {
            continue;
        };
        out.push((path.clone(), id.to_string(), path_params(path)));
    }
    out
}

fn path_params(path: &str) -> Vec<String> {
    path.split('/')
        .filter_map(|s| s.strip_prefix('{')?.strip_suffix('}'))
        .map(str::to_string)
        .collect()
}

/// The schema name (when a `$ref`) and the top-level property names of a
/// response's JSON schema.
fn response_properties(resp: &Value, schemas: &Value) -> (Option<String>, Vec<String>) {
    let Some(mut schema) = resp.pointer("/content/application~1json/schema") else {
        return (None, Vec::new());
    };
    let mut name = None;
    if let Some(r) = schema.get("$ref").and_then(Value::as_str) {
        let n = r.rsplit('/').next().unwrap_or(r);
        name = Some(n.to_string());
        match schemas.get(n) {
            Some(s) => schema = s,
            None => return (name, Vec::new()),
        }
    }
    let props = schema
        .get("properties")
        .and_then(Value::as_object)
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    (name, props)
}

/// Answers whose `id` is a job id (the job that does the work).
const JOB_ANSWERS: &[&str] = &["JobStarted", "ConditionsStarted", "BuildStarted"];

fn add_links(
    post_path: &str,
    responses: &mut Map<String, Value>,
    params: &[(String, String)],
    gets: &[(String, String, Vec<String>)],
    schemas: &Value,
) {
    let own: Vec<&str> = params
        .iter()
        .filter(|(at, _)| at == "path")
        .map(|(_, n)| n.as_str())
        .collect();
    for code in ["201", "202"] {
        let Some(resp) = responses.get_mut(code) else {
            continue;
        };
        let (name, props) = response_properties(resp, schemas);
        let id_is_job = name.as_deref().is_some_and(|n| JOB_ANSWERS.contains(&n));
        let mut links = Map::new();
        let mut link = |get_id: &str, get_params: &[String], field: &str, key: &str| {
            let mut ps = Map::new();
            for p in get_params {
                let value = if p == key {
                    format!("$response.body#/{field}")
                } else if own.contains(&p.as_str()) {
                    format!("$request.path.{p}")
                } else {
                    return;
                };
                ps.insert(p.clone(), Value::String(value));
            }
            links.insert(
                get_id.to_string(),
                json!({"operationId": get_id, "parameters": ps}),
            );
        };
        if props.iter().any(|p| p == "id") {
            // The created resource: `<post path>/{id}` and everything under it.
            let base = format!("{post_path}/{{id}}");
            for (path, id, ps) in gets {
                if path == &base || path.starts_with(&format!("{base}/")) {
                    link(id, ps, "id", "id");
                }
            }
            // A POST on an existing resource (`…/{id}/cancel`): the resource itself.
            if let Some(parent) = post_path.rsplit_once('/').map(|(p, _)| p)
                && parent.ends_with("/{id}")
            {
                for (path, id, ps) in gets {
                    if path == parent {
                        link(id, ps, "id", "id");
                    }
                }
            }
        }
        if props.iter().any(|p| p == "job_id") || (id_is_job && props.iter().any(|p| p == "id")) {
            let field = if id_is_job { "id" } else { "job_id" };
            for (path, id, ps) in gets {
                if path == "/api/v1/jobs/{id}" {
                    link(id, ps, field, "id");
                }
            }
        }
        if props.iter().any(|p| p == "ids") {
            for (path, id, ps) in gets {
                if path == "/api/v1/trajectories/{id}" {
                    link(id, ps, "ids/0", "id");
                }
            }
        }
        if !links.is_empty()
            && let Some(obj) = resp.as_object_mut()
        {
            obj.insert("links".into(), Value::Object(links));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adds_errors_and_links() {
        let mut doc = json!({
            "paths": {
                "/api/v1/things": {"post": {
                    "operationId": "create_thing",
                    "requestBody": {"content": {}},
                    "responses": {"201": {"description": "made", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Made"}}}}}
                }},
                "/api/v1/things/{id}": {"get": {
                    "operationId": "get_thing",
                    "parameters": [{"in": "path", "name": "id"}],
                    "responses": {"200": {"description": "ok"}}
                }},
                "/api/v1/jobs/{id}": {"get": {"operationId": "get_job", "parameters": [{"in": "path", "name": "id"}], "responses": {}}}
            },
            "components": {"schemas": {"Made": {"type": "object", "properties": {"id": {}, "job_id": {}}}}}
        });
        complete(&mut doc);
        let post = &doc["paths"]["/api/v1/things"]["post"]["responses"];
        for code in ["400", "408", "413", "415", "422"] {
            assert!(post.get(code).is_some(), "{code}");
        }
        assert!(post.get("404").is_none());
        assert_eq!(
            post["201"]["links"]["get_thing"]["parameters"]["id"],
            "$response.body#/id"
        );
        assert_eq!(
            post["201"]["links"]["get_job"]["parameters"]["id"],
            "$response.body#/job_id"
        );
        let get = &doc["paths"]["/api/v1/things/{id}"]["get"]["responses"];
        assert!(get.get("404").is_some() && get.get("400").is_some());
        assert!(get.get("415").is_none());
    }
}
