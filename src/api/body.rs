//! Early answers that reach HTTP/2 clients every time ([`hold_request_body`]).
//!
//! **The problem.** Many answers are given before the request body is read: 401/403
//! from [`super::auth`], 404/405 from the fallbacks, 413 from the body limit (on
//! `content-length`, before reading), 415 from the [`super::Json`] extractor, 408
//! from the timeout. Each drops the request and with it hyper's body stream. Once
//! hyper has sent the response and dropped its side too, `h2` (0.4, `maybe_cancel`
//! in `proto/streams/streams.rs`) sees a stream nobody reads while the client is
//! still sending, and resets it with `RST_STREAM(NO_ERROR)` — what RFC 9113 §8.1
//! allows after a complete response. Many clients do not take that well: curl 7.88
//! (nghttp2 1.52) fails with `(92) Stream error in the HTTP/2 framing layer` and
//! throws away the response it was sent. Whether the client was still sending when
//! the reset came is a race (a 14-byte body lost it about half the time; a body
//! larger than the 1 MiB stream window always did).
//!
//! **The fix.** The answer still goes out at once, but the stream is not reset: this
//! outermost middleware shares the request body between the request (the handlers
//! read it as usual, through [`SharedBody`]) and the response ([`HoldingBody`]). When
//! the response body is dropped — hyper has queued its end — whatever the handlers
//! did not read is drained in a background task and discarded, so a client that
//! keeps sending finishes its upload (or, seeing the answer, stops and resets the
//! stream itself) and the stream ends cleanly. The drain is bounded ([`Drain`]: at
//! most `max(server.body_limit_bytes, 4 MiB)` bytes and `server.request_timeout_secs`);
//! past that the body is dropped and h2 resets with `NO_ERROR` as before. Over
//! HTTP/1.1 the same drain lets hyper keep the connection when it is not closed
//! anyway (413 answers `Connection: close`).

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Frame, SizeHint};
use parking_lot::Mutex;

use crate::config::Settings;

/// The least the drain reads before giving up: a client may have several windows
/// (hyper's HTTP/2 stream window is 1 MiB) in flight before it sees the answer.
pub const DRAIN_MIN_BYTES: usize = 4 * 1024 * 1024;

/// How much of an unread request body is drained after the response.
#[derive(Clone, Copy, Debug)]
pub struct Drain {
    /// At most this many bytes.
    pub max_bytes: usize,
    /// For at most this long.
    pub max_time: Duration,
}

impl Drain {
    /// `max(server.body_limit_bytes, DRAIN_MIN_BYTES)` bytes within
    /// `server.request_timeout_secs`.
    pub fn from_settings(settings: &Settings) -> Drain {
        Drain {
            max_bytes: settings.server.body_limit_bytes.max(DRAIN_MIN_BYTES),
            max_time: Duration::from_secs(settings.server.request_timeout_secs.max(1)),
        }
    }
}

/// Middleware (outermost): the request body lives until the response body is done,
/// then what nobody read is drained (bounded by `drain`).
pub async fn hold_request_body(State(drain): State<Drain>, req: Request, next: Next) -> Response {
    let (parts, body) = req.into_parts();
    let shared = Arc::new(Mutex::new(body));
    let req = Request::from_parts(parts, Body::new(SharedBody(shared.clone())));
    let resp = next.run(req).await;
    resp.map(|body| {
        Body::new(HoldingBody {
            body,
            request_body: shared,
            drain,
        })
    })
}

/// The request body as the handlers see it: the same stream, shared with the
/// response so that dropping the request does not drop the stream.
pub struct SharedBody(Arc<Mutex<Body>>);

impl HttpBody for SharedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let mut body = self.0.lock();
        Pin::new(&mut *body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.0.lock().is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.0.lock().size_hint()
    }
}

/// A response body that keeps the request body alive while it is sent, and drains
/// what is left of it when dropped.
pub struct HoldingBody {
    body: Body,
    request_body: Arc<Mutex<Body>>,
    drain: Drain,
}

impl HttpBody for HoldingBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

impl Drop for HoldingBody {
    fn drop(&mut self) {
        // Someone else still reads it (a handler's task): theirs to finish.
        if Arc::strong_count(&self.request_body) > 1 || self.request_body.lock().is_end_stream() {
            return;
        }
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            rt.spawn(drain(self.request_body.clone(), self.drain));
        }
    }
}

/// Reads and discards `body` up to `limits`; returns how many bytes it read and
/// whether it reached the end of the body.
pub async fn drain(body: Arc<Mutex<Body>>, limits: Drain) -> (usize, bool) {
    let mut read = 0usize;
    let mut ended = false;
    let _ = tokio::time::timeout(limits.max_time, async {
        while read < limits.max_bytes {
            let frame =
                futures::future::poll_fn(|cx| Pin::new(&mut *body.lock()).poll_frame(cx)).await;
            match frame {
                Some(Ok(frame)) => read += frame.data_ref().map_or(0, Bytes::len),
                Some(Err(_)) => break,
                None => {
                    ended = true;
                    break;
                }
            }
        }
    })
    .await;
    (read, ended)
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::to_bytes;

    fn limits(max_bytes: usize) -> Drain {
        Drain {
            max_bytes,
            max_time: Duration::from_secs(5),
        }
    }

    #[tokio::test]
    async fn the_request_body_outlives_the_request_and_reads_through() {
        let shared = Arc::new(Mutex::new(Body::from("hello")));
        let req_body = Body::new(SharedBody(shared.clone()));
        let resp = Body::new(HoldingBody {
            body: Body::from("answer"),
            request_body: shared.clone(),
            drain: limits(100),
        });
        assert_eq!(to_bytes(req_body, 100).await.unwrap(), "hello");
        // The request side is gone; the response still holds the stream.
        assert_eq!(Arc::strong_count(&shared), 2);
        assert_eq!(resp.size_hint().exact(), Some(6));
        assert_eq!(to_bytes(resp, 100).await.unwrap(), "answer");
        assert_eq!(Arc::strong_count(&shared), 1);
    }

    #[tokio::test]
    async fn drain_reads_to_the_end_or_the_limit() {
        let chunks = || {
            futures::stream::iter(
                (0..10).map(|_| Ok::<_, std::io::Error>(Bytes::from(vec![b'x'; 1000]))),
            )
        };
        let body = Arc::new(Mutex::new(Body::from_stream(chunks())));
        assert_eq!(drain(body, limits(1 << 20)).await, (10_000, true));
        let body = Arc::new(Mutex::new(Body::from_stream(chunks())));
        assert_eq!(drain(body, limits(2500)).await, (3000, false));
    }
}
