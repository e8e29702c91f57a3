//! The operator page, served by `mrta serve` at `/ui/` from files embedded in the binary
//! (`ui/` at the repository's root: plain HTML, CSS and JavaScript, no build step, nothing from
//! a CDN). The page itself is public; what it shows comes from the API with the key the page
//! asks for when the server has keys, kept for the browser session only.

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;

use crate::ServiceError;

/// The page's routes (not API routes: no key, no slot; what they serve is static).
pub const UI_ROUTES: [&str; 4] = ["/ui", "/ui/", "/ui/sessions/{id}", "/ui/assets/{file}"];

const INDEX: &str = include_str!("../../../../ui/index.html");
const SESSION: &str = include_str!("../../../../ui/session.html");

/// The assets, by name, with their media types.
const ASSETS: [(&str, &str, &str); 6] = [
    ("mrta.css", "text/css; charset=utf-8", include_str!("../../../../ui/mrta.css")),
    ("api.js", "text/javascript; charset=utf-8", include_str!("../../../../ui/api.js")),
    ("list.js", "text/javascript; charset=utf-8", include_str!("../../../../ui/list.js")),
    ("session.js", "text/javascript; charset=utf-8", include_str!("../../../../ui/session.js")),
    ("draw.js", "text/javascript; charset=utf-8", include_str!("../../../../ui/draw.js")),
    ("actions.js", "text/javascript; charset=utf-8", include_str!("../../../../ui/actions.js")),
];

pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route(UI_ROUTES[0], get(|| async { Redirect::permanent("/ui/") }))
        .route(UI_ROUTES[1], get(|| async { page(INDEX) }))
        .route(UI_ROUTES[2], get(|_: Path<String>| async { page(SESSION) }))
        .route(UI_ROUTES[3], get(asset))
}

async fn asset(Path(file): Path<String>) -> Result<Response, ServiceError> {
    let (_, media, text) = (ASSETS.iter().find(|(name, _, _)| *name == file))
        .ok_or(ServiceError::NotFound { what: "page asset", id: file })?;
    Ok(with_headers(text, media))
}

fn page(html: &'static str) -> Response {
    with_headers(html, "text/html; charset=utf-8")
}

/// Everything from this server only (no inline script, no other origin), never cached stale.
fn with_headers(body: &'static str, media: &'static str) -> Response {
    let mut response = body.into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(media));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static("default-src 'self'; img-src 'self' data:; frame-ancestors 'none'"),
    );
    headers.insert(header::REFERRER_POLICY, HeaderValue::from_static("no-referrer"));
    response
}
