//! The operator dashboard at `/ui/`: static files (plain ES modules, CSS, no build
//! step, no third-party code) embedded in the binary with `include_str!`, so a
//! server needs no folder beside it and nothing is ever loaded from the internet.
//!
//! Routes (outside `/api/v1` and the OpenAPI document: they are pages, not API):
//! `GET /` and `GET /ui` redirect to `/ui/`; `GET /ui/` is the single page
//! (`ui/index.html`); `GET /ui/{*path}` one asset of [`ASSETS`]; anything else under
//! `/ui/` is our JSON 404. Every answer carries a `Content-Security-Policy` that only
//! allows this origin (`default-src 'self'`), so the browser itself refuses any
//! attempt to load a script, style, image or socket from elsewhere.
//!
//! The pages read the API as any client would (`/api/v1/…` and `WS /api/v1/stream`)
//! — reads without a token; actions ask for the bearer token once and keep it in
//! `sessionStorage` (see `ui/js/api.js`). Adding a file: put it under `ui/` and add
//! one line to [`ASSETS`]; the unit test `every_file_under_ui_is_served` fails
//! otherwise.

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;

use super::{ApiError, AppState};

/// The policy every dashboard answer carries: this origin only (websockets to this
/// origin included), no inline script; inline `style` attributes are allowed for
/// the SVG charts' generated styles.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self'; \
style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; \
object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

/// One embedded file: its path under `ui/`, content type and bytes.
pub struct Asset {
    /// Path relative to `ui/` (and to `/ui/` in the URL).
    pub path: &'static str,
    /// The `Content-Type` it is served with.
    pub content_type: &'static str,
    /// The file, embedded at compile time.
    pub body: &'static str,
}

macro_rules! asset {
    ($path:literal, $ct:expr) => {
        Asset {
            path: $path,
            content_type: $ct,
            body: include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/ui/", $path)),
        }
    };
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file of the dashboard (what `ui/` holds), embedded.
pub static ASSETS: &[Asset] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("style.css", "text/css; charset=utf-8"),
    asset!("js/main.js", JS),
    asset!("js/api.js", JS),
    asset!("js/dom.js", JS),
    asset!("js/chart.js", JS),
    asset!("js/stream.js", JS),
    asset!("js/pages/apps.js", JS),
    asset!("js/pages/live.js", JS),
    asset!("js/pages/trajectories.js", JS),
    asset!("js/pages/assess.js", JS),
    asset!("js/pages/competency.js", JS),
    asset!("js/pages/runs.js", JS),
];

/// The asset at `path` (relative to `ui/`), if there is one.
pub fn asset(path: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.path == path)
}

/// The dashboard's routes (merged at the root of the application router).
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/", get(to_ui))
        .route("/ui", get(to_ui))
        .route("/ui/", get(index))
        .route("/ui/{*path}", get(file))
}

async fn to_ui() -> Redirect {
    Redirect::to("/ui/")
}

async fn index() -> Response {
    file(Path("index.html".to_string())).await
}

async fn file(Path(path): Path<String>) -> Response {
    match asset(&path) {
        Some(a) => serve(a),
        None => ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no dashboard file `/ui/{path}`"),
        )
        .into_response(),
    }
}

fn serve(a: &Asset) -> Response {
    let mut r = (
        [
            (header::CONTENT_TYPE, a.content_type),
            // Embedded in the binary: a new build is a new server, so let the
            // browser revalidate rather than cache stale modules.
            (header::CACHE_CONTROL, "no-cache"),
        ],
        a.body,
    )
        .into_response();
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    r.headers_mut().insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn files(dir: &std::path::Path, base: &std::path::Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                files(&p, base, out);
            } else {
                out.push(
                    p.strip_prefix(base)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/"),
                );
            }
        }
    }

    #[test]
    fn every_file_under_ui_is_served() {
        let base = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("ui");
        let mut on_disk = Vec::new();
        files(&base, &base, &mut on_disk);
        on_disk.sort();
        let mut served: Vec<String> = ASSETS.iter().map(|a| a.path.to_string()).collect();
        served.sort();
        assert_eq!(on_disk, served, "ui/ and api::ui::ASSETS differ");
    }

    #[test]
    fn no_asset_loads_anything_from_another_origin() {
        for a in ASSETS {
            for needle in ["http://", "https://", "//cdn", "ws://", "wss://"] {
                for (i, _) in a.body.match_indices(needle) {
                    // The only absolute URLs allowed are the SVG/XML namespaces.
                    let rest = &a.body[i..];
                    assert!(
                        rest.starts_with("http://www.w3.org/"),
                        "{} refers to another origin at byte {i}: {}",
                        a.path,
                        &rest[..rest.len().min(60)]
                    );
                }
            }
        }
    }

    #[test]
    fn modules_import_only_embedded_files() {
        for a in ASSETS.iter().filter(|a| a.path.ends_with(".js")) {
            let dir = a.path.rsplit_once('/').map_or("", |(d, _)| d);
            for line in a.body.lines() {
                let l = line.trim();
                if !(l.starts_with("import ") || l.starts_with("} from ")) {
                    continue;
                }
                let Some(spec) = l.split(['"', '\'']).nth(1) else {
                    continue;
                };
                let mut parts: Vec<&str> = if dir.is_empty() {
                    vec![]
                } else {
                    dir.split('/').collect()
                };
                for seg in spec.split('/') {
                    match seg {
                        "." => {}
                        ".." => {
                            parts.pop();
                        }
                        s => parts.push(s),
                    }
                }
                let target = parts.join("/");
                assert!(
                    asset(&target).is_some(),
                    "{} imports `{spec}` = `{target}`, which is not embedded",
                    a.path
                );
            }
        }
    }
}
