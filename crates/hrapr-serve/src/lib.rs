//! `hrapr serve`: HR-APR as a service. Each image sent over HTTP gets the APR's pose, its
//! similarity score S against the feature database, whether S ≥ γ (reliable), and on request
//! the pose refined against the feature field, with as many steps as the schedule gives it.
//!
//! - [`Localizer`]: the loaded models (APR, E, database, field) and the computation of one
//!   batch, the same as `hrapr predict`, `hrapr score` and `hrapr refine` compute it.
//! - [`queue`]: the bounded queue that batches requests arriving together and answers 503 when
//!   full; refinement has its own queue, so that the APR's answers do not wait behind it.
//! - [`api`]: the routes (`POST /v1/localize`, `POST /v1/score`, `GET /health`,
//!   `GET /metrics`), their JSON and their errors.
//! - [`metrics`]: Prometheus counters and histograms.
//!
//! CPU work runs on tokio's blocking threads (and rayon inside them), never on the threads that
//! serve connections. SIGTERM (or Ctrl-C) stops accepting, finishes what is in flight, and
//! [`run`] returns.
#![deny(missing_docs)]

pub mod api;
mod limits;
mod localizer;
pub mod metrics;
pub mod queue;

pub use limits::Limits;
pub use localizer::{
    AprSource, GeometricAnswer, GeometricServing, Localized, Localizer, LocalizerSettings,
    RefineRequest, RefinedPose, RefinementSettings, ServeError,
};
pub use queue::Answer;

use anyhow::{Context, Result};
use std::net::SocketAddr;
use std::sync::Arc;

/// Loads the localizer `settings` describe and serves it on `addr` within `limits` until
/// SIGTERM or Ctrl-C (`hrapr serve`).
pub fn run(settings: &LocalizerSettings, limits: Limits, addr: SocketAddr) -> Result<()> {
    let localizer = Arc::new(Localizer::load(settings)?);
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(serve(localizer, limits, addr))
}

/// Serves `localizer` on `addr` until SIGTERM or Ctrl-C; logs the bound address (port 0 picks a
/// free one) as `listening on http://ADDR`.
pub async fn serve(localizer: Arc<Localizer>, limits: Limits, addr: SocketAddr) -> Result<()> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    let metrics = Arc::new(metrics::Metrics::new());
    let queues = queue::Queues::start(localizer.clone(), limits, metrics.clone());
    let app = api::router(api::AppState {
        localizer,
        queues: queues.clone(),
        metrics,
        limits,
    });
    // Scripts wait for this line on stderr (and read the port from it).
    tracing::info!("listening on http://{bound}");
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("serving")?;
    // Dropping the last queue handle stops the workers once they are idle.
    drop(queues);
    tracing::info!("stopped accepting; requests in flight answered");
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!("cannot listen for SIGTERM ({e}); Ctrl-C still stops the server");
                std::future::pending::<()>().await
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down: finishing the requests in flight");
}
