//! The HTTP API: routes, request parsing, answers and errors.
//!
//! - `POST /v1/localize?refine=none|auto|N` — body: a PNG or JPEG (`Content-Type` image/png or
//!   image/jpeg) → `{"position", "quaternion", "similarity", "reliable", "refined",
//!   "timings_ms", "batch_size"}`.
//! - `POST /v1/score` — `{"position": [3], "embedding": [D], "quaternion"?: [4]}` or an array
//!   of them → `{"similarity", "reliable"}` (or an array).
//! - `GET /health`, `GET /metrics`.
//!
//! Poses follow HR-APR's convention: `position` is the camera centre in world coordinates,
//! `quaternion` (w, x, y, z) the camera-to-world rotation. Every error is JSON
//! `{"error": "..."}`: 400 unusable content, 404 unknown route, 413 body too large, 415 wrong
//! `Content-Type`, 500 a failure (a panic included; the server lives on), 503 a full queue (with
//! `Retry-After`), 504 past the deadline.

use crate::localizer::{Localized, Localizer, RefineRequest, RefinedPose};
use crate::metrics::Metrics;
use crate::queue::{Answer, Failure, Job, Queues};
use crate::Limits;
use axum::body::{Body, Bytes};
use axum::extract::{RawQuery, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use hrapr_geometry::Pose;
use nalgebra::{Point3, Quaternion, UnitQuaternion};
use serde_json::{json, Value};
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::oneshot;
use tower_http::catch_panic::CatchPanicLayer;

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    /// The models.
    pub localizer: Arc<Localizer>,
    /// The queues to the CPU.
    pub queues: Queues,
    /// The metrics.
    pub metrics: Arc<Metrics>,
    /// Batching, queue and request limits.
    pub limits: Limits,
}

/// The service's routes over `state`.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/v1/localize", post(localize))
        .route("/v1/score", post(score))
        .route("/health", get(health))
        .route("/metrics", get(metrics))
        .fallback(not_found)
        // Inside the counting layer, so that panics are counted as the 500s they become.
        .layer(CatchPanicLayer::custom(panicked))
        .layer(middleware::from_fn_with_state(state.clone(), count))
        .with_state(state)
}

/// An error answer: its status and message, as `{"error": message}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// What went wrong.
    pub message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            message: message.into(),
        }
    }

    fn bad(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
}

impl From<Failure> for ApiError {
    fn from(f: Failure) -> Self {
        match f {
            Failure::BadInput(m) => ApiError::bad(m),
            Failure::Busy(m) => ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!("{m}: try again shortly"),
            ),
            Failure::Internal(m) => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, m),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut r = (self.status, Json(json!({ "error": self.message }))).into_response();
        if self.status == StatusCode::SERVICE_UNAVAILABLE {
            r.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        r
    }
}

fn panicked(err: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let what = err
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| err.downcast_ref::<&str>().copied())
        .unwrap_or("unknown");
    tracing::error!("a handler panicked: {what}");
    ApiError::new(
        StatusCode::INTERNAL_SERVER_ERROR,
        format!("internal error (a panic: {what})"),
    )
    .into_response()
}

/// The metrics' route label of a path.
fn route_of(path: &str) -> &'static str {
    match path {
        "/v1/localize" => "localize",
        "/v1/score" => "score",
        "/health" => "health",
        "/metrics" => "metrics",
        _ => "other",
    }
}

async fn count(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let route = route_of(req.uri().path());
    let t = Instant::now();
    let response = next.run(req).await;
    s.metrics
        .request(route, response.status().as_u16(), t.elapsed());
    response
}

async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no such route: POST /v1/localize, POST /v1/score, GET /health, GET /metrics",
    )
}

/// The media type of a request, lower case, without parameters.
fn media_type(headers: &HeaderMap) -> Option<String> {
    let v = headers.get(header::CONTENT_TYPE)?.to_str().ok()?;
    Some(v.split(';').next()?.trim().to_ascii_lowercase())
}

/// The body, refused with 413 beyond the limit.
async fn read_body(headers: &HeaderMap, body: Body, limit: usize) -> Result<Bytes, ApiError> {
    let too_large = || {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("the body is larger than the limit of {limit} bytes"),
        )
    };
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(too_large());
    }
    axum::body::to_bytes(body, limit).await.map_err(|e| {
        if is_length_limit(&e) {
            too_large()
        } else {
            ApiError::bad(format!("cannot read the body: {e}"))
        }
    })
}

fn is_length_limit(e: &axum::Error) -> bool {
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(s) = source {
        if s.is::<http_body_util::LengthLimitError>() {
            return true;
        }
        source = s.source();
    }
    false
}

/// `refine=` of a query string (the only parameter).
fn refine_param(query: Option<&str>) -> Result<RefineRequest, ApiError> {
    let mut refine = RefineRequest::None;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        match key {
            "refine" => refine = value.parse().map_err(ApiError::bad)?,
            other => {
                return Err(ApiError::bad(format!(
                    "unknown query parameter `{other}` (known: refine=none|auto|N)"
                )))
            }
        }
    }
    Ok(refine)
}

fn check_refine(l: &Localizer, refine: RefineRequest, limits: &Limits) -> Result<(), ApiError> {
    if refine != RefineRequest::None && !l.can_refine() {
        return Err(ApiError::bad(
            "refine= needs a feature field: this server was started without --field",
        ));
    }
    if let RefineRequest::Steps(n) = refine {
        if n > limits.max_steps {
            return Err(ApiError::bad(format!(
                "refine={n}: at most {} steps (--max-steps)",
                limits.max_steps
            )));
        }
    }
    Ok(())
}

async fn localize(
    State(s): State<AppState>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Result<Json<Value>, ApiError> {
    let arrived = Instant::now();
    let refine = refine_param(query.as_deref())?;
    check_refine(&s.localizer, refine, &s.limits)?;
    match media_type(&headers).as_deref() {
        Some("image/png" | "image/jpeg" | "image/jpg") => {}
        other => {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                format!(
                    "Content-Type must be image/png or image/jpeg, got {}",
                    other.unwrap_or("none")
                ),
            ))
        }
    }
    let body = read_body(&headers, body, s.limits.max_body_bytes).await?;
    let deadline = arrived + s.limits.timeout;
    let (reply, answer) = oneshot::channel();
    s.queues.submit(Job {
        body,
        refine,
        arrived,
        deadline,
        reply,
    })?;
    match tokio::time::timeout_at(deadline.into(), answer).await {
        Ok(Ok(Ok(answer))) => Ok(Json(answer_json(&answer, arrived))),
        Ok(Ok(Err(failure))) => Err(failure.into()),
        Ok(Err(_)) => Err(ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal error: the computation failed (see the server's log)",
        )),
        Err(_) => Err(ApiError::new(
            StatusCode::GATEWAY_TIMEOUT,
            format!(
                "no answer within the deadline of {} ms (--timeout-ms)",
                s.limits.timeout.as_millis()
            ),
        )),
    }
}

fn pose_json(p: &Pose) -> (Value, Value) {
    let c = p.centre;
    (json!([c.x, c.y, c.z]), json!(p.wxyz()))
}

fn refined_json(r: &RefinedPose) -> Value {
    let (position, quaternion) = pose_json(&r.pose);
    let mut v = json!({
        "position": position,
        "quaternion": quaternion,
        "steps": r.steps,
        "outside_bounds": r.outside_bounds,
    });
    if let Some(g) = &r.geometric {
        v["inliers"] = json!(g.inliers);
        v["geometric"] = json!({
            "accepted": g.accepted,
            "inliers": g.inliers,
            "correspondences": g.correspondences,
            "inlier_ratio": g.inliers as f64 / g.correspondences.max(1) as f64,
            "rms_px": g.rms_px,
        });
    }
    v
}

fn answer_json(a: &Answer, arrived: Instant) -> Value {
    let (position, quaternion) = pose_json(&a.located.pose);
    let mut timings = serde_json::to_value(a.timings).unwrap_or(Value::Null);
    if let Value::Object(m) = &mut timings {
        m.insert("total".into(), json!(arrived.elapsed().as_secs_f64() * 1e3));
    }
    json!({
        "position": position,
        "quaternion": quaternion,
        "similarity": a.located.similarity,
        "reliable": a.located.reliable,
        "refined": a.refined.as_ref().map(refined_json),
        "timings_ms": timings,
        "batch_size": a.batch,
    })
}

/// One query of `/v1/score`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ScoreQuery {
    position: [f64; 3],
    #[serde(default)]
    quaternion: Option<[f64; 4]>,
    embedding: Vec<f32>,
}

fn score_queries(body: &[u8]) -> Result<(Vec<ScoreQuery>, bool), ApiError> {
    let value: Value = serde_json::from_slice(body)
        .map_err(|e| ApiError::bad(format!("the body is not JSON: {e}")))?;
    let parse = |v: Value, what: String| {
        serde_json::from_value::<ScoreQuery>(v).map_err(|e| ApiError::bad(format!("{what}: {e}")))
    };
    match value {
        Value::Array(items) => {
            let queries = items
                .into_iter()
                .enumerate()
                .map(|(i, v)| parse(v, format!("query {i}")))
                .collect::<Result<Vec<_>, _>>()?;
            Ok((queries, true))
        }
        v => Ok((vec![parse(v, "the query".into())?], false)),
    }
}

fn query_pose(q: &ScoreQuery, i: usize, needs_rotation: bool) -> Result<Pose, ApiError> {
    if q.position.iter().any(|v| !v.is_finite()) {
        return Err(ApiError::bad(format!("query {i}: position is not finite")));
    }
    let rotation = match q.quaternion {
        None if needs_rotation => {
            return Err(ApiError::bad(format!(
                "query {i}: this server gates by rotation (--max-angle): give \"quaternion\" [w, x, y, z]"
            )))
        }
        None => UnitQuaternion::identity(),
        Some([w, x, y, z]) => {
            let q4 = Quaternion::new(w, x, y, z);
            let n = q4.norm();
            if !(n.is_finite() && n > 1e-9) {
                return Err(ApiError::bad(format!(
                    "query {i}: quaternion is zero or not finite"
                )));
            }
            UnitQuaternion::from_quaternion(q4)
        }
    };
    let [x, y, z] = q.position;
    Ok(Pose::new(Point3::new(x, y, z), rotation))
}

fn score_answer(l: &Localized) -> Value {
    json!({ "similarity": l.similarity, "reliable": l.reliable })
}

async fn score(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Body,
) -> Result<Json<Value>, ApiError> {
    if media_type(&headers).as_deref() != Some("application/json") {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "Content-Type must be application/json",
        ));
    }
    let body = read_body(&headers, body, s.limits.max_body_bytes).await?;
    let (queries, many) = score_queries(&body)?;
    let dim = s.localizer.embedding_dim();
    let needs_rotation = s.localizer.gates_rotation();
    let mut poses = Vec::with_capacity(queries.len());
    let mut embeddings = Vec::with_capacity(queries.len() * dim);
    for (i, q) in queries.iter().enumerate() {
        if q.embedding.len() != dim {
            return Err(ApiError::bad(format!(
                "query {i}: embedding has {} values, the database's have {dim}",
                q.embedding.len()
            )));
        }
        if q.embedding.iter().any(|v| !v.is_finite()) {
            return Err(ApiError::bad(format!("query {i}: embedding is not finite")));
        }
        poses.push(query_pose(q, i, needs_rotation)?);
        embeddings.extend_from_slice(&q.embedding);
    }
    let l = s.localizer.clone();
    let scored = tokio::task::spawn_blocking(move || l.score(&poses, &embeddings))
        .await
        .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "scoring panicked"))?
        .map_err(|e| ApiError::bad(e.to_string()))?;
    Ok(Json(if many {
        Value::Array(scored.iter().map(score_answer).collect())
    } else {
        score_answer(&scored[0])
    }))
}

async fn health(State(s): State<AppState>) -> Json<Value> {
    let (queue, refine_queue) = s.queues.depths();
    Json(json!({
        "status": "ok",
        "model": s.localizer.description(),
        "gamma": s.localizer.gamma(),
        "embedding_dim": s.localizer.embedding_dim(),
        "refinement": s.localizer.can_refine(),
        "refine_image_size": s.localizer.refine_size(),
        "queue_depth": queue,
        "refine_queue_depth": refine_queue,
    }))
}

async fn metrics(State(s): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        s.metrics.render(),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refine_param_reads_none_auto_and_steps_and_refuses_the_rest() {
        assert_eq!(refine_param(None), Ok(RefineRequest::None));
        assert_eq!(refine_param(Some("refine=auto")), Ok(RefineRequest::Auto));
        assert_eq!(
            refine_param(Some("refine=30")),
            Ok(RefineRequest::Steps(30))
        );
        assert_eq!(refine_param(Some("refine=none")), Ok(RefineRequest::None));
        assert!(refine_param(Some("refine=lots")).is_err());
        assert!(refine_param(Some("refine=-1")).is_err());
        assert!(refine_param(Some("steps=3")).is_err());
    }

    #[test]
    fn score_queries_read_one_or_many_and_name_the_bad_one() {
        let (q, many) = score_queries(br#"{"position": [1, 2, 3], "embedding": [0.5]}"#).unwrap();
        assert!(!many);
        assert_eq!(q[0].position, [1.0, 2.0, 3.0]);
        let (q, many) = score_queries(
            br#"[{"position": [1, 2, 3], "embedding": [1]}, {"position": [0, 0, 0], "embedding": [2], "quaternion": [1, 0, 0, 0]}]"#,
        )
        .unwrap();
        assert!(many);
        assert_eq!(q.len(), 2);
        let e = score_queries(br#"[{"position": [1, 2, 3], "embedding": [1]}, {"position": [0, 0], "embedding": [2]}]"#)
            .unwrap_err();
        assert!(e.message.starts_with("query 1:"), "{}", e.message);
        assert!(score_queries(b"{").is_err());
        assert!(score_queries(br#"{"position": [1, 2, 3], "embedding": [1], "x": 1}"#).is_err());
    }

    async fn error_of(r: Response) -> (StatusCode, Option<String>, Value) {
        let status = r.status();
        let retry = r
            .headers()
            .get(header::RETRY_AFTER)
            .map(|v| v.to_str().unwrap().to_string());
        let body = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
        (status, retry, serde_json::from_slice(&body).unwrap())
    }

    #[tokio::test]
    async fn failures_become_json_errors_with_their_status() {
        let (status, retry, body) = error_of(panicked(Box::new("boom".to_string()))).await;
        assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(retry.is_none());
        assert!(body["error"].as_str().unwrap().contains("boom"));
        let busy = ApiError::from(Failure::Busy("the queue is full")).into_response();
        let (status, retry, body) = error_of(busy).await;
        assert_eq!(
            (status, retry.as_deref()),
            (StatusCode::SERVICE_UNAVAILABLE, Some("1"))
        );
        assert!(body["error"]
            .as_str()
            .unwrap()
            .starts_with("the queue is full"));
        let bad = ApiError::from(Failure::BadInput("x".into())).into_response();
        assert_eq!(error_of(bad).await.0, StatusCode::BAD_REQUEST);
    }

    #[test]
    fn zero_quaternions_are_refused() {
        let q = ScoreQuery {
            position: [0.0; 3],
            quaternion: Some([0.0; 4]),
            embedding: vec![],
        };
        assert!(query_pose(&q, 0, false).is_err());
        let q = ScoreQuery {
            quaternion: None,
            ..q
        };
        assert!(query_pose(&q, 0, true).is_err());
        assert!(query_pose(&q, 0, false).is_ok());
    }
}
