//! The live stream over real WebSockets on loopback, read by a client that is not ours (tokio-tungstenite)
//! and decoded by a CDR decoder that is not ours (the `cdr` crate, through serde structs that mirror the ROS 2
//! message definitions): the clouds equal the PLY files of the same frame point for point; a client that stops
//! reading loses its own oldest frames while publishing never waits and the other client gets every frame;
//! clients come and go; requests the server does not take are answered with a status.
#![allow(clippy::unwrap_used, clippy::expect_used)]
// The message structs mirror whole definitions, as decoding needs; not every field is checked.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use heapscan_fixtures::bin_scene::BinOptions;
use heapscan_pipelines::clouds::{read_classes, write_clouds};
use heapscan_pipelines::fixtures::write_bins;
use heapscan_pipelines::live::{FrameMessages, StreamOptions};
use heapscan_pipelines::progress::Silent;
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions, FrameExtraction, extract_depth_frame, masks_from_labels,
};
use heapscan_pointcloud::ros2::stream::{fixed_topics, frame_messages};
use heapscan_pointcloud::{
    CameraIntrinsics, CloudFormat, ColorImage, DepthImage, DepthPngOptions, LabelImage, PointCloud,
};
use heapscan_serve::live::{LiveOptions, LiveServer};
use serde::Deserialize;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Longest wait for anything over loopback.
const WAIT: Duration = Duration::from_secs(30);

// ROS 2 messages as their definitions read, for the `cdr` crate.
#[derive(Deserialize, Debug)]
struct Time {
    sec: i32,
    nanosec: u32,
}
#[derive(Deserialize, Debug)]
struct Header {
    stamp: Time,
    frame_id: String,
}
#[derive(Deserialize, Debug)]
struct PointField {
    name: String,
    offset: u32,
    datatype: u8,
    count: u32,
}
#[derive(Deserialize, Debug)]
struct PointCloud2 {
    header: Header,
    height: u32,
    width: u32,
    fields: Vec<PointField>,
    is_bigendian: bool,
    point_step: u32,
    row_step: u32,
    data: Vec<u8>,
    is_dense: bool,
}
#[derive(Deserialize, Debug)]
struct Point {
    x: f64,
    y: f64,
    z: f64,
}
#[derive(Deserialize, Debug)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}
#[derive(Deserialize, Debug)]
struct Pose {
    position: Point,
    orientation: Quaternion,
}
#[derive(Deserialize, Debug)]
struct Rgba {
    r: f32,
    g: f32,
    b: f32,
    a: f32,
}
#[derive(Deserialize, Debug)]
struct CompressedImage {
    header: Header,
    format: String,
    data: Vec<u8>,
}
#[derive(Deserialize, Debug)]
struct MeshFile {
    filename: String,
    data: Vec<u8>,
}
#[derive(Deserialize, Debug)]
struct Marker {
    header: Header,
    ns: String,
    id: i32,
    kind: i32,
    action: i32,
    pose: Pose,
    scale: Point,
    color: Rgba,
    lifetime: Time,
    frame_locked: bool,
    points: Vec<Point>,
    colors: Vec<Rgba>,
    texture_resource: String,
    texture: CompressedImage,
    uv_coordinates: Vec<(f32, f32)>,
    text: String,
    mesh_resource: String,
    mesh_file: MeshFile,
    mesh_use_embedded_materials: bool,
}
#[derive(Deserialize, Debug)]
struct MarkerArray {
    markers: Vec<Marker>,
}
#[derive(Deserialize, Debug)]
struct PoseArray {
    header: Header,
    poses: Vec<Pose>,
}
#[derive(Deserialize, Debug)]
struct Transform {
    translation: Point,
    rotation: Quaternion,
}
#[derive(Deserialize, Debug)]
struct TransformStamped {
    header: Header,
    child_frame_id: String,
    transform: Transform,
}
#[derive(Deserialize, Debug)]
struct TfMessage {
    transforms: Vec<TransformStamped>,
}
#[derive(Deserialize, Debug)]
struct Image {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}

/// One frame of an `rgbd` fixture: its extraction from the true labels, the PLY files written from it, and the
/// messages.
struct Frame {
    extraction: FrameExtraction,
    dir: std::path::PathBuf,
    color: ColorImage,
}

fn frames(dir: &Path, count: u64, width: u32, height: u32) -> Vec<Frame> {
    let o = BinOptions { width, height, ..BinOptions::default() };
    write_bins(&dir.join("rgbd"), 5, count, &o, true, &Silent).unwrap();
    (1..=count)
        .map(|i| {
            let scene = dir.join(format!("rgbd/scene_{i:04}"));
            let k = CameraIntrinsics::read(&scene.join("intrinsics.json")).unwrap();
            let depth =
                DepthImage::read_png_for(&scene.join("depth.png"), &DepthPngOptions::default(), &k).unwrap();
            let color = ColorImage::read(&scene.join("color.png")).unwrap();
            let labels = LabelImage::read_png(&scene.join("labels.png")).unwrap();
            let masks = masks_from_labels(&labels, &read_classes(&scene.join("scene.json")).unwrap());
            let b = Backprojector::new(&k).unwrap();
            let extraction =
                extract_depth_frame(&depth, &b, Some(&color), &masks, &ExtractOptions::default()).unwrap();
            let out = dir.join(format!("clouds/{i}"));
            write_clouds(&out, &extraction, CloudFormat::PlyBinary, "ply").unwrap();
            Frame { extraction, dir: out, color }
        })
        .collect()
}

fn messages(f: &Frame, k: u64) -> FrameMessages {
    frame_messages(
        &f.extraction,
        Some(&f.color),
        1_700_000_000_000_000_000 + k * 33_333_333,
        &StreamOptions::default(),
    )
}

async fn connect(server: &LiveServer) -> Ws {
    let mut request = format!("ws://{}/", server.addr()).into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", HeaderValue::from_static("foxglove.websocket.v1"));
    let (ws, response) = tokio_tungstenite::connect_async(request).await.unwrap();
    assert_eq!(response.headers().get("sec-websocket-protocol").unwrap(), "foxglove.websocket.v1");
    ws
}

/// The next text message as JSON.
async fn next_json(ws: &mut Ws) -> serde_json::Value {
    loop {
        let m = tokio::time::timeout(WAIT, ws.next()).await.expect("a message in time").unwrap().unwrap();
        if let Message::Text(t) = m {
            return serde_json::from_str(t.as_str()).unwrap();
        }
    }
}

/// Reads the server info and the advertisements until `n` channels are known: topic → (channel id, schema).
async fn channels(ws: &mut Ws, n: usize) -> BTreeMap<String, (u64, String)> {
    let info = next_json(ws).await;
    assert_eq!(
        (info["op"].as_str(), info["name"].as_str()),
        (Some("serverInfo"), Some("heapscan")),
        "{info}"
    );
    let mut known = BTreeMap::new();
    while known.len() < n {
        let m = next_json(ws).await;
        assert_eq!(m["op"], "advertise", "{m}");
        for c in m["channels"].as_array().unwrap() {
            assert_eq!(
                (c["encoding"].as_str(), c["schemaEncoding"].as_str()),
                (Some("cdr"), Some("ros2msg"))
            );
            let schema_name = c["schemaName"].as_str().unwrap().to_string();
            assert!(
                c["schema"].as_str().unwrap().contains("MSG: std_msgs/Header")
                    || schema_name.ends_with("MarkerArray")
                    || schema_name.ends_with("TFMessage")
            );
            known.insert(c["topic"].as_str().unwrap().to_string(), (c["id"].as_u64().unwrap(), schema_name));
        }
    }
    known
}

async fn subscribe_all(ws: &mut Ws, known: &BTreeMap<String, (u64, String)>) -> BTreeMap<u32, String> {
    let subs: Vec<serde_json::Value> = known
        .values()
        .enumerate()
        .map(|(i, (id, _))| serde_json::json!({"id": i + 100, "channelId": id}))
        .collect();
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
    ws.send(Message::Text(msg.to_string().into())).await.unwrap();
    known.keys().enumerate().map(|(i, topic)| (i as u32 + 100, topic.clone())).collect()
}

/// Binary Message Data: (subscription id, timestamp, payload).
fn message_data(b: &[u8]) -> (u32, u64, &[u8]) {
    assert_eq!(b[0], 1, "opcode");
    (
        u32::from_le_bytes(b[1..5].try_into().unwrap()),
        u64::from_le_bytes(b[5..13].try_into().unwrap()),
        &b[13..],
    )
}

fn points_of(c: &PointCloud2) -> Vec<[f32; 3]> {
    let at = |name: &str| c.fields.iter().find(|f| f.name == name).map(|f| f.offset as usize).unwrap();
    let (x, y, z) = (at("x"), at("y"), at("z"));
    let f = |b: &[u8], o: usize| f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    c.data.chunks_exact(c.point_step as usize).map(|p| [f(p, x), f(p, y), f(p, z)]).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_independent_client_decodes_every_channel_to_the_frames_files() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = frames(tmp.path(), 2, 320, 240);
    let options = LiveOptions { listen: "127.0.0.1:0".parse().unwrap(), ..LiveOptions::default() };
    let server = LiveServer::start(options).await.unwrap();
    // The first frame makes the channels; the client subscribes to every one and gets the second.
    let first = messages(&frames[0], 0);
    let topics: Vec<String> = first.messages.iter().map(|m| m.topic.name.clone()).collect();
    let mut ws = connect(&server).await;
    server.publish(first, Instant::now());
    let known = channels(&mut ws, topics.len()).await;
    assert_eq!(known.keys().cloned().collect::<Vec<_>>().len(), topics.len());
    for t in ["/tf", "/centroids", "/grasp_poses", "/overlay"] {
        assert!(known.contains_key(t), "{t}: {known:?}");
    }
    let subs = subscribe_all(&mut ws, &known).await;
    // Subscriptions are handled before the next frame is published.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let f = &frames[1];
    let second = messages(f, 1);
    let expect = second.messages.len();
    let stamp = second.time_ns;
    server.publish(second, Instant::now());
    let mut seen = BTreeMap::new();
    while seen.len() < expect {
        let m = tokio::time::timeout(WAIT, ws.next()).await.expect("in time").unwrap().unwrap();
        let Message::Binary(b) = m else { continue };
        let (sub, time, payload) = message_data(&b);
        assert_eq!(time, stamp);
        let topic = subs[&sub].clone();
        let schema = known[&topic].1.clone();
        match schema.as_str() {
            "sensor_msgs/msg/PointCloud2" => {
                let c: PointCloud2 = cdr::deserialize(payload).unwrap();
                assert_eq!(
                    (c.header.frame_id.as_str(), c.is_bigendian),
                    ("camera_color_optical_frame", false)
                );
                assert_eq!(
                    (c.header.stamp.sec as u64, c.header.stamp.nanosec as u64),
                    (stamp / 1_000_000_000, stamp % 1_000_000_000)
                );
                assert_eq!(c.row_step, c.point_step * c.width);
                assert!(c.fields.iter().all(|f| f.count == 1 && f.datatype > 0) && c.is_dense);
                let class_id: u32 = topic.rsplit('_').next().unwrap().parse().unwrap();
                let prefix = format!("class_{class_id}_");
                let file = std::fs::read_dir(&f.dir)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .find(|p| p.file_name().unwrap().to_str().unwrap().starts_with(&prefix))
                    .unwrap();
                let ply = PointCloud::read(&file).unwrap();
                let decoded = points_of(&c);
                let want: Vec<[f32; 3]> = ply.positions.iter().map(|p| [p.x, p.y, p.z]).collect();
                assert_eq!((c.width * c.height) as usize, want.len());
                assert_eq!(decoded, want, "{topic}: point for point");
            }
            "visualization_msgs/msg/MarkerArray" => {
                let a: MarkerArray = cdr::deserialize(payload).unwrap();
                assert_eq!(a.markers[0].action, 3, "DELETEALL first");
                let with_summary: Vec<_> =
                    f.extraction.instances.iter().filter_map(|i| i.summary.map(|s| (i.id, s))).collect();
                assert_eq!(a.markers.len(), 1 + 3 * with_summary.len());
                for (id, s) in &with_summary {
                    let sphere =
                        a.markers.iter().find(|m| m.ns == "centroids" && m.id == *id as i32).unwrap();
                    let p = &sphere.pose.position;
                    assert!(
                        (p.x - s.centroid[0] as f64).abs() < 1e-6
                            && (p.z - s.centroid[2] as f64).abs() < 1e-6
                    );
                    let cube = a.markers.iter().find(|m| m.ns == "boxes" && m.id == *id as i32).unwrap();
                    let q = &cube.pose.orientation;
                    assert!(((q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) - 1.0).abs() < 1e-9);
                    assert!(
                        (cube.scale.x - 2.0 * s.obb.half_extents[0] as f64).abs() < 1e-6
                            && cube.color.a < 1.0
                    );
                }
            }
            "geometry_msgs/msg/PoseArray" => {
                let a: PoseArray = cdr::deserialize(payload).unwrap();
                let centroids: Vec<[f32; 3]> =
                    f.extraction.instances.iter().filter_map(|i| i.summary.map(|s| s.centroid)).collect();
                assert_eq!(a.poses.len(), centroids.len());
                for (p, c) in a.poses.iter().zip(&centroids) {
                    assert!((p.position.y - c[1] as f64).abs() < 1e-6);
                }
            }
            "tf2_msgs/msg/TFMessage" => {
                let t: TfMessage = cdr::deserialize(payload).unwrap();
                let t = &t.transforms[0];
                assert_eq!(
                    (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
                    ("world", "camera_color_optical_frame")
                );
                assert_eq!(t.transform.rotation.w, 1.0);
            }
            "sensor_msgs/msg/Image" => {
                let i: Image = cdr::deserialize(payload).unwrap();
                assert_eq!((i.width, i.height, i.encoding.as_str(), i.step), (320, 240, "rgb8", 960));
                assert_eq!(i.data.len(), 320 * 240 * 3);
                // Tinted where an instance is, the colour frame elsewhere.
                let inside: std::collections::BTreeSet<u32> =
                    f.extraction.instances.iter().flat_map(|i| i.pixels.iter().copied()).collect();
                let outside = (0..320 * 240u32).find(|p| !inside.contains(p)).unwrap() as usize;
                assert_eq!(&i.data[3 * outside..3 * outside + 3], &f.color.as_slice()[outside]);
                let p = *inside.iter().next().unwrap() as usize;
                assert_ne!(&i.data[3 * p..3 * p + 3], &f.color.as_slice()[p]);
            }
            other => panic!("unexpected schema {other}"),
        }
        seen.insert(topic, ());
    }
    // The server counts a frame once its last message is on the socket, which may be after the client read it.
    let until = Instant::now() + WAIT;
    while server.stats().clients[0].frames_sent == 0 && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let stats = server.stats();
    assert_eq!(stats.frames_published, 2);
    assert_eq!((stats.clients[0].frames_sent, stats.clients[0].frames_dropped), (1, 0), "{stats:?}");
    assert!(stats.read_to_sent_ms.p50 > 0.0 && stats.latency_samples == 1);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_loses_its_oldest_frames_and_the_others_do_not_wait() {
    const FRAMES: u64 = 80;
    const QUEUE: usize = 8;
    let tmp = tempfile::tempdir().unwrap();
    let frames = frames(tmp.path(), 1, 640, 480);
    let options =
        LiveOptions { listen: "127.0.0.1:0".parse().unwrap(), queue_frames: QUEUE, ..LiveOptions::default() };
    let server = LiveServer::start(options).await.unwrap();
    server.publish(messages(&frames[0], 0), Instant::now());
    let n = frames[0].extraction.classes.len() + 4;
    let mut slow = connect(&server).await;
    let mut fast = connect(&server).await;
    let known = channels(&mut slow, n).await;
    subscribe_all(&mut slow, &known).await;
    let known_fast = channels(&mut fast, n).await;
    let subs = subscribe_all(&mut fast, &known_fast).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let per_frame = messages(&frames[0], 0).messages.len();
    let bytes = messages(&frames[0], 0).bytes();
    assert!(bytes > 1_000_000, "frames large enough to fill a socket: {bytes} bytes");
    // The fast client counts whole frames; the slow one reads nothing from here on.
    let reader = tokio::spawn(async move {
        let (mut got, mut frames) = (0usize, 0u64);
        while frames < FRAMES {
            let Ok(Some(Ok(m))) = tokio::time::timeout(WAIT, fast.next()).await else { break };
            if let Message::Binary(b) = m {
                assert!(subs.contains_key(&message_data(&b).0));
                got += 1;
                if got % per_frame == 0 {
                    frames += 1;
                }
            }
        }
        frames
    });
    let mut longest = Duration::ZERO;
    for k in 1..=FRAMES {
        let m = messages(&frames[0], k);
        let t = Instant::now();
        server.publish(m, Instant::now());
        longest = longest.max(t.elapsed());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let fast_frames = reader.await.unwrap();
    let stats = server.stats();
    let (s, f) = (&stats.clients[0], &stats.clients[1]);
    assert_eq!(fast_frames, FRAMES, "{stats:?}");
    assert_eq!(f.frames_dropped, 0, "{stats:?}");
    // Every frame was sent, dropped, is queued, or is the one its socket is stuck on.
    assert!(
        s.frames_dropped > 0 && s.frames_sent + s.frames_dropped + QUEUE as u64 + 1 >= FRAMES,
        "{stats:?}"
    );
    assert!(longest < Duration::from_millis(50), "publishing waited {longest:?}");
    drop(slow);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_come_and_go_and_requests_it_does_not_take_get_a_status() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = frames(tmp.path(), 1, 160, 120);
    let options = LiveOptions { listen: "127.0.0.1:0".parse().unwrap(), ..LiveOptions::default() };
    let server = LiveServer::start(options).await.unwrap();
    let addr = server.addr();
    // Without the subprotocol: refused. A plain GET: a page saying what to do.
    let plain = format!("ws://{addr}/").into_client_request().unwrap();
    let refused = tokio_tungstenite::connect_async(plain).await.unwrap_err().to_string();
    assert!(refused.contains("400"), "{refused}");
    let page = reqwest::get(format!("http://{addr}/")).await.unwrap().text().await.unwrap();
    assert!(page.contains("Foxglove") && page.contains(&addr.to_string()), "{page}");

    let mut a = connect(&server).await;
    let info = next_json(&mut a).await;
    assert_eq!(info["op"], "serverInfo");
    assert_eq!(next_json(&mut a).await["channels"].as_array().map(Vec::len), Some(0));
    for (request, level, words) in [
        (
            serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99}]}),
            2,
            "not advertised",
        ),
        (serde_json::json!({"op": "getParameters", "parameterNames": []}), 1, "getParameters"),
    ] {
        a.send(Message::Text(request.to_string().into())).await.unwrap();
        let s = next_json(&mut a).await;
        assert_eq!((s["op"].as_str(), s["level"].as_u64()), (Some("status"), Some(level)), "{s}");
        assert!(s["message"].as_str().unwrap().contains(words), "{s}");
    }
    // The topics every frame has are advertised before the first frame, the clouds' with it.
    server.announce(&fixed_topics(true));
    let fixed = next_json(&mut a).await;
    let topics: Vec<&str> =
        fixed["channels"].as_array().unwrap().iter().map(|c| c["topic"].as_str().unwrap()).collect();
    assert_eq!(topics, ["/tf", "/centroids", "/grasp_poses", "/overlay"]);
    let m = messages(&frames[0], 0);
    let n = m.messages.len();
    server.publish(m, Instant::now());
    assert_eq!(next_json(&mut a).await["channels"].as_array().map(Vec::len), Some(n - 4));
    a.close(None).await.unwrap();
    drop(a);
    let until = Instant::now() + WAIT;
    while server.client_count() > 0 && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(server.client_count(), 0);
    server.publish(messages(&frames[0], 1), Instant::now());
    // A later client is told every channel at once and gets the next frame.
    let mut b = connect(&server).await;
    let known = channels(&mut b, n).await;
    let subs = subscribe_all(&mut b, &known).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    server.publish(messages(&frames[0], 2), Instant::now());
    let mut got = 0;
    while got < n {
        let m = tokio::time::timeout(WAIT, b.next()).await.expect("in time").unwrap().unwrap();
        if let Message::Binary(d) = m {
            assert!(subs.contains_key(&message_data(&d).0));
            got += 1;
        }
    }
    let until = Instant::now() + WAIT;
    while server.stats().clients[1].frames_sent == 0 && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let stats = server.stats();
    assert_eq!(stats.clients.len(), 2);
    assert!(
        !stats.clients[0].connected && stats.clients[1].connected && stats.clients[1].frames_sent == 1,
        "{stats:?}"
    );
    server.stop().await;
}
