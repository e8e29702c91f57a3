//! The REST handlers that read sessions without changing them: the list, one session's state,
//! its forecast, routes and grid (what clients and the operator page draw).

use std::sync::Arc;

use axum::Json;
use axum::extract::{Extension, Path, State};
use serde_json::json;

use crate::api::v1::views as v1;
use crate::core::calls;
use crate::{App, ServiceError, Tenant};

type Result<T> = std::result::Result<T, ServiceError>;

pub async fn list_sessions(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
) -> Result<Json<serde_json::Value>> {
    let sessions = calls::sessions_of(&app, tenant).await?;
    Ok(Json(json!({"sessions": sessions})))
}

pub async fn get_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<v1::SessionView>> {
    Ok(Json(calls::view(&app, tenant, id).await?))
}

pub async fn get_forecast(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<v1::Forecast>> {
    let forecast = calls::forecast(&app, tenant, id).await?;
    Ok(Json(Arc::unwrap_or_clone(forecast).into()))
}

pub async fn get_routes(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<v1::Routes>> {
    Ok(Json(calls::routes(&app, tenant, id).await?))
}

pub async fn get_session_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<v1::SessionMap>> {
    Ok(Json(calls::session_map(&app, tenant, id).await?))
}
