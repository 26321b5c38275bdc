//! How the service batches, queues and bounds requests.

use std::time::Duration;

/// How the service batches, queues and bounds requests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Most images one pass of E / the APR takes.
    pub batch: usize,
    /// How long the first request of a batch waits for others.
    pub batch_wait: Duration,
    /// Requests waiting for E / the APR (and, apart, for refinement) beyond which new ones get 503.
    pub max_queue: usize,
    /// Per-request deadline: past it the answer is 504.
    pub timeout: Duration,
    /// Largest request body, bytes: beyond it 413.
    pub max_body_bytes: usize,
    /// Most refinement steps `refine=N` may ask for.
    pub max_steps: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            batch: 8,
            batch_wait: Duration::from_millis(5),
            max_queue: 64,
            timeout: Duration::from_secs(30),
            max_body_bytes: 16 << 20,
            max_steps: 200,
        }
    }
}
