//! The two bounded queues between the HTTP handlers and the CPU: images wait for a batch of E /
//! the APR (up to `batch` within `batch_wait`), then those that asked for refinement wait for
//! the refiner, one query at a time (each refinement uses every core). A full queue refuses at
//! once ([`Failure::Busy`], 503); a job whose client has gone (its deadline passed) is skipped.

use crate::localizer::{Localized, Localizer, RefineRequest, RefinedPose, ServeError};
use crate::metrics::Metrics;
use crate::Limits;
use axum::body::Bytes;
use image::RgbImage;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// Why a job got no answer.
#[derive(Debug, Clone, PartialEq)]
pub enum Failure {
    /// The request's content cannot be used (400).
    BadInput(String),
    /// A queue is full (503).
    Busy(&'static str),
    /// The server failed (500).
    Internal(String),
}

/// Milliseconds spent on a request, by stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Waiting for a batch.
    pub queue: f64,
    /// Decoding the image.
    pub decode: f64,
    /// E and the APR (the whole batch's pass).
    pub apr: f64,
    /// S (the whole batch).
    pub score: f64,
    /// Waiting for the refiner.
    pub refine_queue: f64,
    /// Refining.
    pub refine: f64,
}

/// What `/v1/localize` answers.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Pose, S, reliable.
    pub located: Localized,
    /// The refined pose, when asked for.
    pub refined: Option<RefinedPose>,
    /// Time by stage.
    pub timings: Timings,
    /// Images in the batch this one went through E / the APR with.
    pub batch: usize,
}

/// One image waiting.
pub struct Job {
    /// The encoded image.
    pub body: Bytes,
    /// What refinement it asks for.
    pub refine: RefineRequest,
    /// When it arrived.
    pub arrived: Instant,
    /// Past this, its client has been answered 504: no more work on it.
    pub deadline: Instant,
    /// Where its answer goes.
    pub reply: oneshot::Sender<Result<Answer, Failure>>,
}

impl Job {
    fn abandoned(&self) -> bool {
        self.reply.is_closed() || Instant::now() >= self.deadline
    }

    fn answer(self, result: Result<Answer, Failure>) {
        // The client may have gone meanwhile: nothing to tell it.
        let _ = self.reply.send(result);
    }
}

/// A job's answer so far and its decoded image (for the refiner), or why it has none.
type Located = Result<(Answer, RgbImage), Failure>;

/// A located image waiting for refinement.
struct RefineJob {
    job: Job,
    image: RgbImage,
    answer: Answer,
    enqueued: Instant,
}

/// The queues' handles (cheap to clone); the workers stop when every handle is dropped.
#[derive(Clone)]
pub struct Queues {
    apr: mpsc::Sender<Job>,
    depth: Arc<Depths>,
}

#[derive(Default)]
struct Depths {
    apr: AtomicUsize,
    refine: AtomicUsize,
}

impl Depths {
    fn publish(&self, metrics: &Metrics) {
        metrics.queues(
            self.apr.load(Ordering::Relaxed),
            self.refine.load(Ordering::Relaxed),
        );
    }
}

impl Queues {
    /// Starts the batching and refinement workers on the current tokio runtime.
    pub fn start(localizer: Arc<Localizer>, limits: Limits, metrics: Arc<Metrics>) -> Self {
        let (apr_tx, apr_rx) = mpsc::channel(limits.max_queue);
        let (refine_tx, refine_rx) = mpsc::channel(limits.max_queue);
        let depth = Arc::new(Depths::default());
        let worker = Worker {
            localizer,
            limits,
            metrics,
            depth: depth.clone(),
        };
        tokio::spawn(worker.clone().batches(apr_rx, refine_tx));
        tokio::spawn(worker.refinements(refine_rx));
        Queues { apr: apr_tx, depth }
    }

    /// Queues a job, or refuses it at once when the queue is full.
    pub fn submit(&self, job: Job) -> Result<(), Failure> {
        self.depth.apr.fetch_add(1, Ordering::Relaxed);
        match self.apr.try_send(job) {
            Ok(()) => Ok(()),
            Err(_) => {
                self.depth.apr.fetch_sub(1, Ordering::Relaxed);
                Err(Failure::Busy("the queue is full"))
            }
        }
    }

    /// Requests waiting for E / the APR, and for refinement.
    pub fn depths(&self) -> (usize, usize) {
        (
            self.depth.apr.load(Ordering::Relaxed),
            self.depth.refine.load(Ordering::Relaxed),
        )
    }
}

#[derive(Clone)]
struct Worker {
    localizer: Arc<Localizer>,
    limits: Limits,
    metrics: Arc<Metrics>,
    depth: Arc<Depths>,
}

impl Worker {
    /// Collects batches and runs each on a blocking thread, one batch at a time.
    async fn batches(self, mut rx: mpsc::Receiver<Job>, refine: mpsc::Sender<RefineJob>) {
        while let Some(first) = rx.recv().await {
            let mut jobs = vec![first];
            let until = tokio::time::Instant::now() + self.limits.batch_wait;
            while jobs.len() < self.limits.batch {
                match tokio::time::timeout_at(until, rx.recv()).await {
                    Ok(Some(job)) => jobs.push(job),
                    _ => break,
                }
            }
            self.depth.apr.fetch_sub(jobs.len(), Ordering::Relaxed);
            self.depth.publish(&self.metrics);
            jobs.retain(|j| !j.abandoned());
            if jobs.is_empty() {
                continue;
            }
            let w = self.clone();
            // A panic drops the jobs, and with them their reply channels: their handlers
            // answer 500 and the loop goes on.
            let Ok(done) = tokio::task::spawn_blocking(move || w.run_batch(jobs)).await else {
                tracing::error!("a batch panicked; its requests were answered 500");
                continue;
            };
            for (job, result) in done {
                self.route(job, result, &refine);
            }
        }
    }

    /// Answers a located job, or passes it to the refiner.
    fn route(&self, job: Job, result: Located, refine: &mpsc::Sender<RefineJob>) {
        let (answer, image) = match result {
            Ok(ok) => ok,
            Err(e) => return job.answer(Err(e)),
        };
        if job.refine == RefineRequest::None {
            return job.answer(Ok(answer));
        }
        self.depth.refine.fetch_add(1, Ordering::Relaxed);
        let waiting = RefineJob {
            job,
            image,
            answer,
            enqueued: Instant::now(),
        };
        if let Err(e) = refine.try_send(waiting) {
            self.depth.refine.fetch_sub(1, Ordering::Relaxed);
            let waiting = match e {
                mpsc::error::TrySendError::Full(w) | mpsc::error::TrySendError::Closed(w) => w,
            };
            waiting
                .job
                .answer(Err(Failure::Busy("the refinement queue is full")));
        }
        self.depth.publish(&self.metrics);
    }

    /// Decodes a batch's images, then locates the decoded ones together.
    fn run_batch(&self, jobs: Vec<Job>) -> Vec<(Job, Located)> {
        let start = Instant::now();
        let decoded: Vec<(Result<RgbImage, Failure>, Duration)> = jobs
            .par_iter()
            .map(|j| {
                let t = Instant::now();
                (decode(&j.body), t.elapsed())
            })
            .collect();
        // The decoded images move into the batch; each job keeps whether its image decoded.
        let mut images = Vec::with_capacity(decoded.len());
        let decoded: Vec<(Result<(), Failure>, Duration)> = decoded
            .into_iter()
            .map(|(r, t)| (r.map(|img| images.push(img)), t))
            .collect();
        self.metrics.batch(images.len());
        let located = if images.is_empty() {
            Ok((Vec::new(), Default::default()))
        } else {
            self.localizer.locate(&images)
        };
        if let Ok((_, times)) = &located {
            self.metrics.stage("apr", times.apr);
            self.metrics.stage("score", times.score);
        }
        let mut located = located.map(|(l, t)| (l.into_iter(), t));
        let n = images.len();
        let mut images = images.into_iter();
        jobs.into_iter()
            .zip(decoded)
            .map(|(job, (image, decode_time))| {
                let queue = start.duration_since(job.arrived);
                self.metrics.stage("queue", queue);
                self.metrics.stage("decode", decode_time);
                let result = image.and_then(|()| {
                    let image = images.next().expect("one image per decoded job");
                    let (located, times) = match &mut located {
                        Ok((l, t)) => (l.next().expect("one answer per image"), *t),
                        Err(e) => return Err(Failure::Internal(format!("{e:#}"))),
                    };
                    let timings = Timings {
                        queue: ms(queue),
                        decode: ms(decode_time),
                        apr: ms(times.apr),
                        score: ms(times.score),
                        ..Timings::default()
                    };
                    let answer = Answer {
                        located,
                        refined: None,
                        timings,
                        batch: n,
                    };
                    Ok((answer, image))
                });
                (job, result)
            })
            .collect()
    }

    /// Refines queued jobs one after the other, each on a blocking thread.
    async fn refinements(self, mut rx: mpsc::Receiver<RefineJob>) {
        while let Some(waiting) = rx.recv().await {
            self.depth.refine.fetch_sub(1, Ordering::Relaxed);
            self.depth.publish(&self.metrics);
            if waiting.job.abandoned() {
                continue;
            }
            let w = self.clone();
            if tokio::task::spawn_blocking(move || w.refine_one(waiting))
                .await
                .is_err()
            {
                tracing::error!("a refinement panicked; its request was answered 500");
            }
        }
    }

    fn refine_one(&self, waiting: RefineJob) {
        let RefineJob {
            job,
            image,
            mut answer,
            enqueued,
        } = waiting;
        let t = Instant::now();
        answer.timings.refine_queue = ms(t.duration_since(enqueued));
        let cancelled = || job.abandoned();
        let refined = self
            .localizer
            .refine(&image, &answer.located, job.refine, &cancelled);
        let elapsed = t.elapsed();
        self.metrics
            .stage("refine_queue", t.duration_since(enqueued));
        self.metrics.stage("refine", elapsed);
        let result = match refined {
            Ok(r) => {
                if let Some(r) = &r {
                    self.metrics.refined(r.steps);
                }
                answer.refined = r;
                answer.timings.refine = ms(elapsed);
                Ok(answer)
            }
            Err(ServeError::BadInput(m)) => Err(Failure::BadInput(m)),
            Err(ServeError::Internal(e)) => Err(Failure::Internal(format!("{e:#}"))),
        };
        job.answer(result);
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// A PNG or JPEG body as RGB (what `hrapr predict` reads from a file).
pub fn decode(bytes: &[u8]) -> Result<RgbImage, Failure> {
    if bytes.is_empty() {
        return Err(Failure::BadInput(
            "empty body: send the image's bytes".into(),
        ));
    }
    let format = image::guess_format(bytes)
        .map_err(|_| Failure::BadInput("the body is neither a PNG nor a JPEG image".into()))?;
    if !matches!(format, image::ImageFormat::Png | image::ImageFormat::Jpeg) {
        return Err(Failure::BadInput(format!(
            "the body is a {format:?} image; send a PNG or a JPEG"
        )));
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    // A few kilobytes of PNG can claim gigapixels: bound what one request may make us allocate.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    reader.limits(limits);
    let img = reader
        .decode()
        .map_err(|e| Failure::BadInput(format!("cannot decode the image: {e}")))?;
    Ok(img.into_rgb8())
}

/// Longest side of an image the service decodes.
pub const MAX_SIDE: u32 = 8192;

/// Most bytes decoding one image may allocate.
const MAX_DECODED_BYTES: u64 = 256 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_refuses_what_is_not_a_whole_png_or_jpeg() {
        let mut png = Vec::new();
        image::RgbImage::from_pixel(4, 3, image::Rgb([10, 20, 30]))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let img = decode(&png).unwrap();
        assert_eq!(
            (img.dimensions(), img.get_pixel(2, 1).0),
            ((4, 3), [10, 20, 30])
        );
        for bad in [&b""[..], b"not an image", &png[..png.len() / 2]] {
            assert!(matches!(decode(bad), Err(Failure::BadInput(_))), "{bad:?}");
        }
        // Small in bytes, too wide to decode.
        let mut wide = Vec::new();
        image::GrayImage::new(MAX_SIDE + 1, 1)
            .write_to(
                &mut std::io::Cursor::new(&mut wide),
                image::ImageFormat::Png,
            )
            .unwrap();
        assert!(wide.len() < 1000);
        assert!(matches!(decode(&wide), Err(Failure::BadInput(_))));
    }
}
