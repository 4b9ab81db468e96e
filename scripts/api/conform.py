#!/usr/bin/env python3
"""Checks one answer against the server's OpenAPI document (used by scripts/api/common.sh).

    conform.py DOC.json METHOD PATH STATUS BODY_FILE CONTENT_TYPE

The operation is the document's path template that matches PATH (literal segments
preferred over parameters); the status must be documented for it, the content type
must be one it documents, and a JSON body must validate against the documented
schema (JSON Schema 2020-12, `$ref`s into the document's components). Exits 1 with
the reason otherwise. Needs `jsonschema_rs` (schemathesis brings it: .venv-contract).
"""
import json
import re
import sys

import jsonschema_rs


def main():
    doc_file, method, path, status, body_file, ctype = sys.argv[1:7]
    doc = json.load(open(doc_file))
    path = path.split("?", 1)[0]
    best = None
    for template, item in doc["paths"].items():
        pattern = "^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, path) and method.lower() in item:
            literal = sum(1 for s in template.split("/") if not s.startswith("{"))
            if best is None or literal > best[0]:
                best = (literal, template, item[method.lower()])
    if best is None:
        sys.exit(f"{method} {path}: no such operation in the document")
    _, template, op = best
    resp = op.get("responses", {}).get(status)
    if resp is None:
        sys.exit(f"{method} {template}: status {status} is not documented ({', '.join(op.get('responses', {}))})")
    content = resp.get("content")
    if not content:
        return
    media = ctype.split(";")[0].strip().lower()
    if media not in content:
        sys.exit(f"{method} {template} {status}: content type {media} is not documented ({', '.join(content)})")
    schema = content[media].get("schema")
    if schema is None or not (media == "application/json" or media.endswith("+json")):
        return
    body = json.load(open(body_file))
    root = dict(schema)
    root["components"] = doc.get("components", {})
    try:
        jsonschema_rs.Draft202012Validator(root).validate(body)
    except jsonschema_rs.ValidationError as e:
        where = "/".join(str(p) for p in e.instance_path)
        sys.exit(f"{method} {template} {status}: the body does not match its schema at `{where}`: {e.message[:300]}")


if __name__ == "__main__":
    main()
