//! [`Json`]: axum's JSON extractor/response with our error shape.
//!
//! As an extractor it answers
//! - 415 `unsupported_media_type` without `Content-Type: application/json`,
//! - 413 `payload_too_large` over `server.body_limit_bytes`,
//! - 400 `invalid_json` for malformed JSON (with line/column),
//! - 422 `invalid_field` when the JSON does not fit the type (wrong type, unknown
//!   field under `deny_unknown_fields`, missing field), with `details.field` the
//!   dotted path of the offending field (`scenario.params.x`, `episodes`, `items[2].y`).
//!
//! As a response it serialises like `axum::Json`.

use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Request};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::json;

use super::ApiError;

/// JSON body extractor and response (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct Json<T>(pub T);

impl<T, S> FromRequest<S> for Json<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(v)) => Ok(Json(v)),
            Err(rejection) => Err(map_rejection(rejection)),
        }
    }
}

impl<T: Serialize> IntoResponse for Json<T> {
    fn into_response(self) -> Response {
        axum::Json(self.0).into_response()
    }
}

/// Maps axum's JSON rejection to our error shape.
pub fn map_rejection(rejection: JsonRejection) -> ApiError {
    match rejection {
        JsonRejection::MissingJsonContentType(_) => ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "expected a request body with `Content-Type: application/json`",
        ),
        JsonRejection::JsonSyntaxError(e) => {
            let inner = source_text(&e).unwrap_or_else(|| e.body_text());
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "invalid_json",
                format!("malformed JSON: {inner}"),
            )
        }
        JsonRejection::JsonDataError(e) => {
            let inner = source_text(&e).unwrap_or_else(|| e.body_text());
            let (field, message) = split_path(&inner);
            let message = message.to_string();
            match field {
                Some(field) => ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "invalid_field",
                    format!("invalid {field}: {message}"),
                )
                .with_details(json!({ "field": field, "reason": message })),
                None => ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "invalid_field",
                    message.clone(),
                )
                .with_details(json!({ "reason": message })),
            }
        }
        JsonRejection::BytesRejection(e) => {
            let status = e.status();
            if status == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(
                    status,
                    "payload_too_large",
                    "request body is larger than the server's limit",
                )
            } else {
                ApiError::new(status, ApiError::code_for_status(status), e.body_text())
            }
        }
        other => ApiError::bad_request(other.body_text()),
    }
}

fn source_text(e: &dyn std::error::Error) -> Option<String> {
    e.source().map(|s| s.to_string())
}

/// Splits serde_path_to_error's `path: message` and folds `missing/unknown field
/// `x`` into the path. Returns (field, message).
fn split_path(text: &str) -> (Option<String>, &str) {
    let (path, message) = match text.split_once(": ") {
        Some((p, m)) if !p.is_empty() && !p.contains(char::is_whitespace) => (Some(p), m),
        _ => (None, text),
    };
    let path = path.filter(|p| *p != ".");
    let named = ["missing field `", "unknown field `"]
        .iter()
        .find_map(|prefix| message.strip_prefix(prefix))
        .and_then(|rest| rest.split('`').next());
    let field = match (path, named) {
        (Some(p), Some(n)) if !p.ends_with(n) => Some(format!("{p}.{n}")),
        (Some(p), _) => Some(p.to_string()),
        (None, Some(n)) => Some(n.to_string()),
        (None, None) => None,
    };
    (field, message)
}

#[cfg(test)]
mod tests {
    use super::split_path;

    #[test]
    fn paths_and_field_names_are_extracted() {
        assert_eq!(
            split_path("episodes: invalid type: string \"x\", expected u32 at line 1 column 15")
                .0
                .as_deref(),
            Some("episodes")
        );
        assert_eq!(
            split_path("missing field `app` at line 1 column 2")
                .0
                .as_deref(),
            Some("app")
        );
        assert_eq!(
            split_path(
                "scenario: unknown field `bogus`, expected one of `a`, `b` at line 1 column 9"
            )
            .0
            .as_deref(),
            Some("scenario.bogus")
        );
        assert_eq!(
            split_path("items[2].y: invalid type: null, expected f64")
                .0
                .as_deref(),
            Some("items[2].y")
        );
        assert_eq!(split_path("invalid type: null, expected a map").0, None);
    }
}
