//! Helpers of the binary's end-to-end tests.
#![allow(clippy::expect_used, clippy::unwrap_used, dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs the binary with arguments.
pub fn heapscan(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_heapscan")).args(args).output().expect("run heapscan")
}

/// One 160x120 rgbd fixture scene with four items in `dir`.
pub fn small_rgbd(dir: &Path) {
    let out = dir.to_str().expect("utf-8");
    let args = [
        "fixtures",
        "rgbd",
        "--out",
        out,
        "--width",
        "160",
        "--height",
        "120",
        "--items-min",
        "4",
        "--items-max",
        "4",
    ];
    assert!(heapscan(&args).status.success());
}

/// What a live client heard: per frame stamp, per topic, (message type, CDR payload).
pub type Heard = std::collections::BTreeMap<u64, std::collections::BTreeMap<String, (String, Vec<u8>)>>;

/// A client of the live stream at `addr` that subscribes to every channel as it is advertised, until the
/// server closes the connection (at most a minute without a message).
#[allow(dead_code)]
pub fn listen(addr: &str) -> Heard {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    rt.block_on(async {
        let mut request = format!("ws://{addr}/").into_client_request().expect("request");
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse().expect("header"));
        let (mut ws, _) = tokio_tungstenite::connect_async(request).await.expect("connect");
        let mut topics = std::collections::BTreeMap::new();
        let mut heard = Heard::new();
        while let Ok(Some(Ok(m))) = tokio::time::timeout(std::time::Duration::from_secs(60), ws.next()).await
        {
            match m {
                Message::Text(t) => {
                    let v: serde_json::Value = serde_json::from_str(t.as_str()).expect("JSON");
                    if v["op"] == "advertise" {
                        let mut subs = Vec::new();
                        for c in v["channels"].as_array().expect("channels") {
                            let id = c["id"].as_u64().expect("id");
                            let topic = c["topic"].as_str().expect("topic").to_string();
                            topics.insert(
                                id as u32,
                                (topic, c["schemaName"].as_str().expect("schema").to_string()),
                            );
                            subs.push(serde_json::json!({"id": id, "channelId": id}));
                        }
                        let s = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                        ws.send(Message::Text(s.to_string().into())).await.expect("send");
                    }
                }
                Message::Binary(b) => {
                    let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
                    let time = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
                    let (topic, schema) = topics[&sub].clone();
                    heard.entry(time).or_default().insert(topic, (schema, b[13..].to_vec()));
                }
                Message::Close(_) => break,
                _ => {}
            }
        }
        heard
    })
}

/// Starts `heapscan` with `args` (one of them `--live 127.0.0.1:0`) and returns the process and the address
/// it printed on stderr.
#[allow(dead_code)]
pub fn spawn_live(args: &[&str]) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_heapscan"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn heapscan");
    let mut stderr = std::io::BufReader::new(child.stderr.take().expect("stderr"));
    let mut line = String::new();
    while !line.contains("ws://") {
        line.clear();
        assert!(stderr.read_line(&mut line).expect("stderr") > 0, "heapscan ended before it listened");
    }
    let addr =
        line.split("ws://").nth(1).and_then(|l| l.split_whitespace().next()).expect("address").to_string();
    // Keep reading stderr so that the process never blocks on a full pipe.
    std::thread::spawn(move || {
        let mut sink = String::new();
        while stderr.read_line(&mut sink).is_ok_and(|n| n > 0) {
            sink.clear();
        }
    });
    (child, addr)
}
