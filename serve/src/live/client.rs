//! One client of the live server, from the WebSocket handshake to its close: its requests read, its queue of
//! frames and control messages written.

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade, rejection::WebSocketUpgradeRejection};
use axum::extract::{ConnectInfo, State};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use heapscan_pipelines::live::Latency;
use tokio::sync::{Notify, watch};

use super::protocol::{ClientMessage, SUBPROTOCOL, ServerMessage, message_data};
use super::{CLIENT_LATENCY_SAMPLES, Client, ClientQueue, ClientStats, LATENCY_SAMPLES, Shared, lock};

pub(super) type AppState = (Arc<Shared>, watch::Receiver<bool>);

pub(super) async fn upgrade(
    State((shared, stop)): State<AppState>,
    ConnectInfo(addr): ConnectInfo<SocketAddr>,
    headers: axum::http::HeaderMap,
    ws: std::result::Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Response {
    let Ok(ws) = ws else {
        let host =
            headers.get(axum::http::header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("this address");
        let text = format!(
            "heapscan live stream ({SUBPROTOCOL}): in Foxglove, Open connection, Foxglove WebSocket, ws://{host}/\n"
        );
        return (StatusCode::OK, text).into_response();
    };
    let ws = ws.protocols([SUBPROTOCOL]);
    if ws.selected_protocol() != Some(&HeaderValue::from_static(SUBPROTOCOL)) {
        return (StatusCode::BAD_REQUEST, format!("this server speaks the {SUBPROTOCOL} subprotocol only\n"))
            .into_response();
    }
    ws.max_message_size(1 << 20).on_upgrade(move |socket| serve_client(shared, stop, socket, addr))
}

/// One client from handshake to close.
async fn serve_client(
    shared: Arc<Shared>,
    mut stop: watch::Receiver<bool>,
    socket: WebSocket,
    addr: SocketAddr,
) {
    let id = {
        let mut n = lock(&shared.next_client);
        *n += 1;
        *n
    };
    let channels = lock(&shared.channels).list.clone();
    let mut control = VecDeque::from([ServerMessage::ServerInfo {
        name: shared.name.clone(),
        capabilities: vec![],
        session_id: shared.session_id.clone(),
    }]);
    control.push_back(ServerMessage::Advertise { channels });
    let client = Arc::new(Client {
        notify: Notify::new(),
        queue: Mutex::new(ClientQueue {
            subscriptions: HashMap::new(),
            frames: VecDeque::new(),
            control,
            stats: ClientStats {
                id,
                addr,
                frames_sent: 0,
                frames_dropped: 0,
                messages_sent: 0,
                connected: true,
                read_to_sent_ms: Latency::default(),
                publish_to_sent_ms: Latency::default(),
            },
            latency: VecDeque::new(),
        }),
    });
    lock(&shared.clients).insert(id, client.clone());
    client.notify.notify_one();
    tracing::info!(client = id, %addr, "live client connected");
    let (mut tx, mut rx) = socket.split();
    let reader = {
        let (client, shared) = (client.clone(), shared.clone());
        async move {
            while let Some(Ok(msg)) = rx.next().await {
                match msg {
                    Message::Text(text) => handle_request(&shared, &client, text.as_str()),
                    Message::Binary(_) => status(
                        &client,
                        2,
                        "this server does not take client messages (no clientPublish)".into(),
                    ),
                    Message::Close(_) => break,
                    Message::Ping(_) | Message::Pong(_) => {}
                }
            }
        }
    };
    let writer = {
        let (client, shared) = (client.clone(), shared.clone());
        async move {
            loop {
                client.notify.notified().await;
                loop {
                    let (controls, frame, subs) = {
                        let mut q = lock(&client.queue);
                        let controls: Vec<ServerMessage> = q.control.drain(..).collect();
                        let frame = q.frames.pop_front();
                        let subs = if frame.is_some() { q.subscriptions.clone() } else { HashMap::new() };
                        (controls, frame, subs)
                    };
                    for c in controls {
                        let Ok(text) = serde_json::to_string(&c) else { continue };
                        if tx.send(Message::Text(text.into())).await.is_err() {
                            return;
                        }
                    }
                    let Some(frame) = frame else { break };
                    let mut sent = 0;
                    for (channel, data) in &frame.messages {
                        let Some(&sub) = subs.get(channel) else { continue };
                        if tx
                            .send(Message::Binary(message_data(sub, frame.time_ns, data).into()))
                            .await
                            .is_err()
                        {
                            return;
                        }
                        sent += 1;
                    }
                    if sent > 0 {
                        let (read, publish) = (frame.read_at.elapsed(), frame.published_at.elapsed());
                        let sample = (read.as_secs_f64() * 1e3, publish.as_secs_f64() * 1e3);
                        {
                            let mut q = lock(&client.queue);
                            q.stats.frames_sent += 1;
                            q.stats.messages_sent += sent;
                            if q.latency.len() >= CLIENT_LATENCY_SAMPLES {
                                q.latency.pop_front();
                            }
                            q.latency.push_back(sample);
                        }
                        let mut l = lock(&shared.latency);
                        if l.0.len() >= LATENCY_SAMPLES {
                            l.0.pop_front();
                            l.1.pop_front();
                        }
                        l.0.push_back(sample.0);
                        l.1.push_back(sample.1);
                    }
                }
            }
        }
    };
    tokio::select! {
        _ = reader => {}
        _ = writer => {}
        _ = stop.wait_for(|s| *s) => {}
    }
    if let Some(c) = lock(&shared.clients).remove(&id) {
        let mut stats = lock(&c.queue).stats();
        stats.connected = false;
        lock(&shared.gone).push(stats);
    }
    tracing::info!(client = id, "live client left");
}

fn status(client: &Client, level: u8, message: String) {
    lock(&client.queue).control.push_back(ServerMessage::Status { level, message });
    client.notify.notify_one();
}

/// A client's text message: subscriptions change; anything else is answered with a status.
fn handle_request(shared: &Shared, client: &Client, text: &str) {
    let msg: ClientMessage = match serde_json::from_str(text) {
        Ok(m) => m,
        Err(e) => {
            let op = serde_json::from_str::<serde_json::Value>(text)
                .ok()
                .and_then(|v| v.get("op").and_then(|o| o.as_str()).map(str::to_string));
            let message = match op {
                Some(op) => format!("operation '{op}' is not supported by this server ({e})"),
                None => format!("not a protocol message: {e}"),
            };
            return status(client, 1, message);
        }
    };
    match msg {
        ClientMessage::Subscribe { subscriptions } => {
            let known = lock(&shared.channels).list.len() as u32;
            let mut problems = Vec::new();
            {
                let mut q = lock(&client.queue);
                for s in subscriptions {
                    if s.channel_id == 0 || s.channel_id > known {
                        problems.push(format!("channel {} is not advertised", s.channel_id));
                    } else if q.subscriptions.values().any(|&id| id == s.id) {
                        problems.push(format!("subscription id {} is already in use", s.id));
                    } else {
                        q.subscriptions.insert(s.channel_id, s.id);
                    }
                }
            }
            for p in problems {
                status(client, 2, p);
            }
        }
        ClientMessage::Unsubscribe { subscription_ids } => {
            lock(&client.queue).subscriptions.retain(|_, id| !subscription_ids.contains(id));
        }
    }
}
