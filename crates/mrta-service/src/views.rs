//! The REST handlers that read sessions without changing them: the list, one session's state,
//! its forecast, routes and grid (what clients and the operator page draw).

use std::sync::Arc;

use axum::Json;
use axum::extract::{Extension, Path, State};
use serde_json::json;

use super::{App, ServiceError, Tenant, Work};

type Result<T> = std::result::Result<T, ServiceError>;

pub async fn list_sessions(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
) -> Result<Json<serde_json::Value>> {
    let sessions = app.clone().exec.blocking(Work::Bulk, move || app.sessions_of(&tenant)).await?;
    Ok(Json(json!({"sessions": sessions})))
}

pub async fn get_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<super::SessionView>> {
    // the session's lock is a blocking one: taken on the pool, never on the executor
    Ok(Json(app.clone().exec.blocking(Work::Decision, move || app.view(&tenant, &id)).await?))
}

pub async fn get_forecast(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<mrta_core::fleet::Forecast>> {
    let forecast = app.clone().exec.blocking(Work::Bulk, move || app.forecast(&tenant, &id)).await?;
    Ok(Json(Arc::unwrap_or_clone(forecast)))
}

pub async fn get_routes(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<super::Routes>> {
    Ok(Json(app.clone().exec.blocking(Work::Decision, move || app.routes(&tenant, &id)).await?))
}

pub async fn get_session_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<super::served::SessionMap>> {
    Ok(Json(app.clone().exec.blocking(Work::Decision, move || app.session_map(&tenant, &id)).await?))
}
