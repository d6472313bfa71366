//! The live stream to the robot: a WebSocket server speaking the Foxglove WebSocket protocol v1
//! ([`protocol`]) that publishes each frame's ROS 2 messages ([`heapscan_pipelines::live`]) to every subscribed
//! client, so Foxglove (or a robot's bridge) sees the clouds, markers, grasp poses and overlay as they are made.
//!
//! Each client has its own queue of whole frames, [`LiveOptions::queue_frames`] long: publishing never waits
//! for a client, and a client that reads too slowly loses its oldest frames (counted in [`ClientStats`]),
//! never part of one, while the others go on at the frame rate. Clients connect and leave at any time; each is
//! told every channel on connecting, and new ones (a class seen for the first time) as they appear.
//!
//! ```no_run
//! # fn run() -> heapscan_serve::Result<()> {
//! use heapscan_serve::live::{LiveOptions, LiveServer};
//!
//! let server = LiveServer::start_blocking(LiveOptions::default())?;
//! println!("open ws://{} in Foxglove", server.addr());
//! # Ok(()) }
//! ```

mod client;
pub mod protocol;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use axum::Router;
use axum::routing::get;
use heapscan_pipelines::live::{FrameMessages, FrameSink, Latency, Topic};
use serde::Serialize;
use tokio::sync::{Notify, watch};

use crate::{Error, Result};
use protocol::{Channel, ServerMessage};

/// Latency samples kept (the most recent).
const LATENCY_SAMPLES: usize = 100_000;
/// The same per client.
const CLIENT_LATENCY_SAMPLES: usize = 10_000;

/// How the live server runs.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Address to listen on (`127.0.0.1:8765`, Foxglove's default; port 0 picks a free one).
    pub listen: SocketAddr,
    /// Whole frames queued per client before its oldest is dropped (4).
    pub queue_frames: usize,
    /// The name clients are told.
    pub name: String,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self { listen: SocketAddr::from(([127, 0, 0, 1], 8765)), queue_frames: 4, name: "heapscan".into() }
    }
}

impl LiveOptions {
    /// Refuses an empty queue.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if self.queue_frames == 0 {
            return Err(Error::option("queue_frames", "a client's queue must hold at least one frame"));
        }
        Ok(())
    }
}

/// One client's figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClientStats {
    /// The server's number for it, from 1 in order of connection.
    pub id: u64,
    /// Where it connects from.
    pub addr: SocketAddr,
    /// Frames of which it was sent at least one message.
    pub frames_sent: u64,
    /// Frames dropped from its queue because it read too slowly.
    pub frames_dropped: u64,
    /// Binary messages sent.
    pub messages_sent: u64,
    /// Still connected.
    pub connected: bool,
    /// Its frames, from being read to the last message on its socket (a slow client's include its queue).
    pub read_to_sent_ms: Latency,
    /// Its frames, from [`LiveServer::publish`] to the last message on its socket.
    pub publish_to_sent_ms: Latency,
}

/// What the server has done.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LiveStats {
    /// Frames handed to the server.
    pub frames_published: u64,
    /// Every client seen, in order of connection.
    pub clients: Vec<ClientStats>,
    /// Per frame and client: from the frame being read to its last message written to the client's socket.
    pub read_to_sent_ms: Latency,
    /// Per frame and client: from [`LiveServer::publish`] to the last message written.
    pub publish_to_sent_ms: Latency,
    /// Samples behind the percentiles.
    pub latency_samples: usize,
}

/// A frame as the clients' queues hold it.
struct QueuedFrame {
    time_ns: u64,
    read_at: Instant,
    published_at: Instant,
    messages: Vec<(u32, Vec<u8>)>,
}

struct ClientQueue {
    subscriptions: HashMap<u32, u32>,
    frames: VecDeque<Arc<QueuedFrame>>,
    control: VecDeque<ServerMessage>,
    stats: ClientStats,
    /// (read → sent, publish → sent) of its latest frames (ms).
    latency: VecDeque<(f64, f64)>,
}

impl ClientQueue {
    fn stats(&self) -> ClientStats {
        let read: Vec<f64> = self.latency.iter().map(|l| l.0).collect();
        let publish: Vec<f64> = self.latency.iter().map(|l| l.1).collect();
        ClientStats {
            read_to_sent_ms: Latency::of(&read),
            publish_to_sent_ms: Latency::of(&publish),
            ..self.stats.clone()
        }
    }
}

struct Client {
    notify: Notify,
    queue: Mutex<ClientQueue>,
}

#[derive(Default)]
struct Channels {
    list: Vec<Channel>,
    by_topic: HashMap<String, u32>,
}

struct Shared {
    name: String,
    session_id: String,
    queue_frames: usize,
    channels: Mutex<Channels>,
    clients: Mutex<BTreeMap<u64, Arc<Client>>>,
    gone: Mutex<Vec<ClientStats>>,
    next_client: Mutex<u64>,
    frames_published: Mutex<u64>,
    latency: Mutex<(VecDeque<f64>, VecDeque<f64>)>,
}

/// A poisoned lock (a panicked client task) still holds consistent queues: take it.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running live server.
pub struct LiveServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    shutdown: watch::Sender<bool>,
    http: Option<tokio::task::JoinHandle<()>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl LiveServer {
    /// Binds the address and starts serving on the current tokio runtime.
    ///
    /// # Errors
    /// Invalid options; an address that cannot be bound.
    pub async fn start(options: LiveOptions) -> Result<LiveServer> {
        options.validate()?;
        let listener = tokio::net::TcpListener::bind(options.listen)
            .await
            .map_err(|e| Error::Listen { addr: options.listen, source: e })?;
        let addr = listener.local_addr().map_err(|e| Error::Listen { addr: options.listen, source: e })?;
        let session_id = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis())
            .to_string();
        let shared = Arc::new(Shared {
            name: options.name.clone(),
            session_id,
            queue_frames: options.queue_frames,
            channels: Mutex::new(Channels::default()),
            clients: Mutex::new(BTreeMap::new()),
            gone: Mutex::new(Vec::new()),
            next_client: Mutex::new(0),
            frames_published: Mutex::new(0),
            latency: Mutex::new((VecDeque::new(), VecDeque::new())),
        });
        let (shutdown, stop) = watch::channel(false);
        let app = Router::new()
            .route("/", get(client::upgrade))
            .with_state((shared.clone(), stop.clone()))
            .into_make_service_with_connect_info::<SocketAddr>();
        let mut stopping = stop;
        let http = tokio::spawn(async move {
            let served = axum::serve(listener, app)
                .with_graceful_shutdown(async move {
                    let _ = stopping.wait_for(|s| *s).await;
                })
                .await;
            if let Err(e) = served {
                tracing::error!(error = %e, "the live server stopped");
            }
        });
        tracing::info!(%addr, "live stream listening");
        Ok(LiveServer { shared, addr, shutdown, http: Some(http), runtime: None })
    }

    /// As [`LiveServer::start`], on a runtime of its own (one thread) for a caller without one.
    ///
    /// # Errors
    /// As [`LiveServer::start`]; a runtime that cannot be made.
    pub fn start_blocking(options: LiveOptions) -> Result<LiveServer> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("heapscan-live")
            .enable_all()
            .build()
            .map_err(|e| Error::io("tokio runtime", e))?;
        let mut server = runtime.block_on(Self::start(options))?;
        server.runtime = Some(runtime);
        Ok(server)
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        lock(&self.shared.clients).len()
    }

    /// Advertises topics before any frame carries them, so that clients can subscribe first; topics already
    /// known are left as they are.
    pub fn announce(&self, topics: &[Topic]) {
        let mut advertised = Vec::new();
        {
            let mut ch = lock(&self.shared.channels);
            for t in topics {
                channel_of(&mut ch, t, &mut advertised);
            }
        }
        self.advertise(advertised);
    }

    /// Tells every client of new channels.
    fn advertise(&self, channels: Vec<Channel>) {
        if channels.is_empty() {
            return;
        }
        for client in lock(&self.shared.clients).values() {
            lock(&client.queue).control.push_back(ServerMessage::Advertise { channels: channels.clone() });
            client.notify.notify_one();
        }
    }

    /// Queues one frame for every client; never waits. `read_at` is when the frame was read, for the latency.
    pub fn publish(&self, frame: FrameMessages, read_at: Instant) {
        let shared = &self.shared;
        let mut advertised = Vec::new();
        let messages: Vec<(u32, Vec<u8>)> = {
            let mut ch = lock(&shared.channels);
            frame
                .messages
                .into_iter()
                .map(|m| (channel_of(&mut ch, &m.topic, &mut advertised), m.data))
                .collect()
        };
        let queued =
            Arc::new(QueuedFrame { time_ns: frame.time_ns, read_at, published_at: Instant::now(), messages });
        *lock(&shared.frames_published) += 1;
        for client in lock(&shared.clients).values() {
            {
                let mut q = lock(&client.queue);
                if !advertised.is_empty() {
                    q.control.push_back(ServerMessage::Advertise { channels: advertised.clone() });
                }
                if q.frames.len() >= shared.queue_frames {
                    q.frames.pop_front();
                    q.stats.frames_dropped += 1;
                }
                q.frames.push_back(queued.clone());
            }
            client.notify.notify_one();
        }
    }

    /// What it has done so far.
    pub fn stats(&self) -> LiveStats {
        let shared = &self.shared;
        let mut clients: Vec<ClientStats> = lock(&shared.gone).clone();
        clients.extend(lock(&shared.clients).values().map(|c| lock(&c.queue).stats()));
        clients.sort_by_key(|c| c.id);
        let (read, publish) = &*lock(&shared.latency);
        let read: Vec<f64> = read.iter().copied().collect();
        let publish: Vec<f64> = publish.iter().copied().collect();
        LiveStats {
            frames_published: *lock(&shared.frames_published),
            clients,
            read_to_sent_ms: Latency::of(&read),
            publish_to_sent_ms: Latency::of(&publish),
            latency_samples: read.len(),
        }
    }

    /// Waits until `n` clients are connected, at most `timeout`; whether they are.
    pub fn wait_for_clients(&self, n: usize, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        while self.client_count() < n {
            if Instant::now() >= until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }

    /// Waits until every connected client's queue is empty (all frames sent or dropped), at most `timeout`, and
    /// gives up early when no client has taken a frame for half a second (a client that stopped reading is not
    /// waited for); whether all were sent.
    pub fn wait_until_sent(&self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        let (mut last, mut since) = (u64::MAX, Instant::now());
        loop {
            let (pending, taken) = lock(&self.shared.clients).values().fold((false, 0), |(p, t), c| {
                let q = lock(&c.queue);
                (p || !q.frames.is_empty(), t + q.stats.frames_sent + q.stats.frames_dropped)
            });
            if !pending {
                return true;
            }
            if taken != last {
                (last, since) = (taken, Instant::now());
            }
            if Instant::now() >= until || since.elapsed() > Duration::from_millis(500) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Stops: no new connections, every client closed.
    pub async fn stop(mut self) {
        let _ = self.shutdown.send(true);
        if let Some(h) = self.http.take() {
            let _ = h.await;
        }
    }

    /// [`LiveServer::stop`] for a server made by [`LiveServer::start_blocking`] (or from outside a runtime).
    pub fn stop_blocking(mut self) {
        match self.runtime.take() {
            Some(rt) => {
                rt.block_on(async move { self.stop().await });
                rt.shutdown_timeout(Duration::from_secs(1));
            }
            None => {
                let _ = self.shutdown.send(true);
            }
        }
    }
}

impl FrameSink for LiveServer {
    fn publish(&self, frame: FrameMessages, read_at: Instant) {
        LiveServer::publish(self, frame, read_at);
    }

    fn announce(&self, topics: &[Topic]) {
        LiveServer::announce(self, topics);
    }
}

/// The channel of a topic, made (and listed in `advertised`) the first time the topic is seen.
fn channel_of(ch: &mut Channels, t: &Topic, advertised: &mut Vec<Channel>) -> u32 {
    if let Some(&id) = ch.by_topic.get(&t.name) {
        return id;
    }
    let id = ch.list.len() as u32 + 1;
    let c = Channel {
        id,
        topic: t.name.clone(),
        encoding: "cdr".into(),
        schema_name: t.schema_name.into(),
        schema: t.schema.into(),
        schema_encoding: "ros2msg".into(),
    };
    ch.list.push(c.clone());
    ch.by_topic.insert(t.name.clone(), id);
    advertised.push(c);
    id
}
