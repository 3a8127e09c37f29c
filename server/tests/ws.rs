//! WebSocket sessions against the real server on an ephemeral loopback port.

mod common;

use std::sync::Arc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use protocol::stream::{FrameHeader, ServerMessage};
use relight_server::http::Limits;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use common::contract::WsChecked;

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn start() -> String {
    let state = common::plane_state(Limits {
        max_body_bytes: 64 * 1024,
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;
    format!("ws://{addr}/v1/scenes/plane/stream")
}

async fn connect(url: &str) -> Socket {
    tokio_tungstenite::connect_async(url).await.unwrap().0
}

/// Sends `v`, which the document's `ControlMessage` schema must accept unless `v` is one of the
/// suite's deliberately bad messages (see [`send_raw`]).
async fn send(ws: &mut Socket, v: Value) {
    ws.send_checked(v).await.unwrap();
}

/// Sends `v` unchecked.
async fn send_raw(ws: &mut Socket, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

enum Incoming {
    Text(ServerMessage),
    Frame(FrameHeader, Vec<u8>),
}

async fn recv(ws: &mut Socket) -> Incoming {
    loop {
        // Every message the suite sees is one the OpenAPI document describes.
        let m = tokio::time::timeout(Duration::from_secs(20), ws.next_checked())
            .await
            .expect("a message within 20 s")
            .unwrap()
            .unwrap();
        match m {
            Message::Text(t) => return Incoming::Text(serde_json::from_str(&t).unwrap()),
            Message::Binary(b) => {
                let (h, img) = FrameHeader::decode(&b).unwrap();
                return Incoming::Frame(h, img.to_vec());
            }
            _ => continue,
        }
    }
}

async fn expect_error(ws: &mut Socket, code: &str) {
    match recv(ws).await {
        Incoming::Text(ServerMessage::Error { code: c, .. }) => assert_eq!(c, code),
        Incoming::Text(m) => panic!("expected error {code}, got {m:?}"),
        Incoming::Frame(h, _) => panic!("expected error {code}, got frame {h:?}"),
    }
}

async fn expect_frame(ws: &mut Socket) -> (FrameHeader, Vec<u8>) {
    match recv(ws).await {
        Incoming::Frame(h, img) => (h, img),
        Incoming::Text(m) => panic!("expected a frame, got {m:?}"),
    }
}

async fn hello(ws: &mut Socket) {
    send(ws, json!({"type": "hello", "protocol_version": 1})).await;
    match recv(ws).await {
        Incoming::Text(ServerMessage::Welcome {
            scene,
            max_in_flight,
        }) => {
            assert_eq!((scene.id.as_str(), max_in_flight), ("plane", 2));
        }
        _ => panic!("expected welcome"),
    }
}

/// The next frame, acknowledged.
async fn acked_frame(ws: &mut Socket) -> (FrameHeader, Vec<u8>) {
    let (h, img) = expect_frame(ws).await;
    send(ws, json!({"type": "ack", "frame": h.frame})).await;
    (h, img)
}

fn coefficients(terms: &[(u32, f32)]) -> Value {
    json!({"kind": "coefficients", "lighting": {"resolution": 8, "terms": terms.iter().map(|&(i, v)| json!({"index": i, "rgb": [v, v * 0.5, 0.25]})).collect::<Vec<_>>()}})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_flow_errors_and_delta_equals_full() {
    let url = start().await;
    let mut ws = connect(&url).await;
    // Anything before hello is refused, and the session stays open.
    send(&mut ws, json!({"type": "ack", "frame": 0})).await;
    expect_error(&mut ws, "hello_required").await;
    send(&mut ws, json!({"type": "hello", "protocol_version": 99})).await;
    expect_error(&mut ws, "protocol_version").await;
    hello(&mut ws).await;

    send(&mut ws, json!({"type": "set_lighting", "seq": 1, "lighting": {"kind": "environment", "name": "sunset", "terms": 64}})).await;
    let (h, img) = expect_frame(&mut ws).await;
    assert_eq!((h.frame, h.control_seq, h.width, h.height), (0, 1, 64, 48));
    assert_eq!(image::load_from_memory(&img).unwrap().width(), 64);
    send(&mut ws, json!({"type": "ack", "frame": 0})).await;

    // Recoverable errors, each with its code and the message's seq.
    ws.send(Message::Text("{oops".into())).await.unwrap();
    expect_error(&mut ws, "invalid_json").await;
    send_raw(&mut ws, json!({"type": "levitate", "seq": 2})).await;
    expect_error(&mut ws, "invalid_message").await;
    send(&mut ws, json!({"type": "update_lighting", "seq": 3, "resolution": 8, "changes": [{"index": 999, "rgb": [1, 1, 1]}]})).await;
    expect_error(&mut ws, "index_out_of_range").await;
    send(
        &mut ws,
        json!({"type": "update_lighting", "seq": 4, "resolution": 16, "changes": []}),
    )
    .await;
    expect_error(&mut ws, "resolution_mismatch").await;
    send(
        &mut ws,
        json!({"type": "set_material", "seq": 5, "material": {"roughness": 0.3}}),
    )
    .await;
    expect_error(&mut ws, "unsupported_for_mode").await;
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 6, "mode": "triple_product"}),
    )
    .await;
    expect_error(&mut ws, "unknown_mode").await;
    send(
        &mut ws,
        json!({"type": "set_view", "seq": 7, "view": {"kind": "preset", "name": "nope"}}),
    )
    .await;
    expect_error(&mut ws, "unknown_camera").await;
    ws.send(Message::Binary(vec![1, 2, 3].into()))
        .await
        .unwrap();
    expect_error(&mut ws, "binary_not_accepted").await;

    // Delta equals full: A then delta D in one session, A+D in a fresh one.
    send(&mut ws, json!({"type": "set_lighting", "seq": 10, "lighting": coefficients(&[(0, 1.0), (70, 0.5), (200, 2.0)])})).await;
    let (h, _) = expect_frame(&mut ws).await;
    assert_eq!(h.control_seq, 10);
    send(&mut ws, json!({"type": "ack", "frame": h.frame})).await;
    send(&mut ws, json!({"type": "update_lighting", "seq": 11, "resolution": 8, "changes": [{"index": 70, "rgb": [0, 0, 0]}, {"index": 5, "rgb": [0.3, 0.15, 0.25]}, {"index": 200, "rgb": [1.0, 0.5, 0.25]}]})).await;
    let (h, delta_img) = expect_frame(&mut ws).await;
    assert_eq!(h.control_seq, 11);

    let mut fresh = connect(&url).await;
    hello(&mut fresh).await;
    send(&mut fresh, json!({"type": "set_lighting", "seq": 1, "lighting": coefficients(&[(0, 1.0), (5, 0.3), (200, 1.0)])})).await;
    let (_, full_img) = expect_frame(&mut fresh).await;
    assert_eq!(
        delta_img, full_img,
        "a delta update and the equivalent full update give the same frame"
    );
}

/// Control messages that arrive together (a browser's lighting update and its backdrop, written
/// at once) are applied together: the next frame reflects both, and none shows the first alone (a
/// lighting with the previous edit's backdrop). Twenty pairs: a session that raced the render
/// against the second message would show a half-applied pair in about half of them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_that_arrive_together_get_one_frame() {
    let url = start().await;
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 1, "lighting": coefficients(&[(0, 1.0), (5, 0.3)])}),
    )
    .await;
    assert_eq!(acked_frame(&mut ws).await.0.control_seq, 1);
    for k in 0..20u32 {
        let (update, backdrop) = (2 + 2 * k, 3 + 2 * k);
        let messages = [
            json!({"type": "update_lighting", "seq": update, "resolution": 8, "changes": [{"index": 5, "rgb": [0.1 + 0.05 * k as f32, 0.2, 0.3]}]}),
            json!({"type": "set_backdrop", "seq": backdrop, "backdrop": {"name": "sunset", "rotation_deg": 10.0 * k as f32}}),
        ];
        for m in &messages {
            common::contract::served().check_component("ControlMessage", m);
            ws.feed(Message::Text(m.to_string().into())).await.unwrap();
        }
        ws.flush().await.unwrap();
        let (h, _) = acked_frame(&mut ws).await;
        assert_eq!(
            h.control_seq, backdrop,
            "pair {k}: the frame reflects both messages"
        );
    }
}

/// A backdrop carried by `update_lighting` is the `set_backdrop` that would follow it: the same
/// frame, in one message. An unknown one refuses the whole update, which changes nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_updates_backdrop_is_a_set_backdrop_in_the_same_step() {
    let url = start().await;
    let changes =
        json!([{"index": 5, "rgb": [0.9, 0.2, 0.3]}, {"index": 40, "rgb": [0.1, 0.1, 0.4]}]);
    let backdrop = json!({"name": "sunset", "rotation_deg": 40.0, "exposure_ev": 0.5});
    let start_session = || async {
        let mut ws = connect(&url).await;
        hello(&mut ws).await;
        send(&mut ws, json!({"type": "set_lighting", "seq": 1, "lighting": coefficients(&[(0, 1.0), (5, 0.3)])})).await;
        assert_eq!(acked_frame(&mut ws).await.0.control_seq, 1);
        ws
    };
    let mut one = start_session().await;
    send(&mut one, json!({"type": "update_lighting", "seq": 2, "resolution": 8, "changes": changes, "backdrop": backdrop})).await;
    let together = frame_for(&mut one, 2).await;
    let mut two = start_session().await;
    send(
        &mut two,
        json!({"type": "update_lighting", "seq": 2, "resolution": 8, "changes": changes}),
    )
    .await;
    send(
        &mut two,
        json!({"type": "set_backdrop", "seq": 3, "backdrop": backdrop}),
    )
    .await;
    assert_eq!(
        frame_for(&mut two, 3).await,
        together,
        "one message or two, the same frame"
    );

    send(&mut one, json!({"type": "update_lighting", "seq": 3, "resolution": 8, "changes": [{"index": 0, "rgb": [9.0, 9.0, 9.0]}], "backdrop": {"name": "nowhere"}})).await;
    expect_error(&mut one, "unknown_environment").await;
    send(
        &mut one,
        json!({"type": "update_lighting", "seq": 4, "resolution": 8, "changes": []}),
    )
    .await;
    assert_eq!(
        frame_for(&mut one, 4).await,
        together,
        "the refused update changed nothing"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bursts_coalesce_and_frames_in_flight_are_bounded() {
    let url = start().await;
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    // A burst of 60 updates, no acks: at most two frames come before an ack, and the last state is
    // eventually rendered in far fewer than 60 frames.
    for seq in 1..=60u32 {
        send(&mut ws, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": seq % 50, "rgb": [1.0, 1.0, 1.0]}]})).await;
    }
    let (a, _) = expect_frame(&mut ws).await;
    let (b, _) = expect_frame(&mut ws).await;
    assert_eq!((a.frame, b.frame), (0, 1));
    // Nothing more without an ack.
    assert!(
        tokio::time::timeout(Duration::from_millis(500), ws.next())
            .await
            .is_err(),
        "a third frame arrived unacknowledged"
    );
    let mut frames = 2;
    let mut last = b;
    while last.control_seq != 60 {
        send(&mut ws, json!({"type": "ack", "frame": last.frame})).await;
        last = expect_frame(&mut ws).await.0;
        frames += 1;
    }
    assert!(frames < 60, "{frames} frames for 60 updates");
    // A slow client (this one, never acking now) does not slow another session.
    let mut other = connect(&url).await;
    hello(&mut other).await;
    send(&mut other, json!({"type": "set_lighting", "seq": 1, "lighting": {"kind": "environment", "name": "city"}})).await;
    let (h, _) = expect_frame(&mut other).await;
    assert_eq!(h.control_seq, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interactive_client_over_the_update_limit_loses_nothing() {
    // 5 updates a second (bursts of 10). The client does what a browser dragging a light does:
    // one update_lighting per frame, and an ack for every frame, far over the limit.
    let state = common::plane_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        max_messages_per_second: 5,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");

    // Acks alone draw nothing from the update limit: after 60 of them an update applies at once.
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    for frame in 0..60 {
        send(&mut ws, json!({"type": "ack", "frame": frame})).await;
    }
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 1, "lighting": coefficients(&[(0, 1.0)])}),
    )
    .await;
    let (h, _) = expect_frame(&mut ws).await;
    assert_eq!(h.control_seq, 1);
    assert_eq!(
        common::metric(&addr, "relight_session_updates_deferred_total").await,
        0
    );
    send(&mut ws, json!({"type": "ack", "frame": h.frame})).await;

    // 40 edits, each sent when a frame arrives (or every 10 ms while none does), each acked.
    let mut lighting = std::collections::BTreeMap::from([(0u32, [1.0f32, 0.5, 0.25])]);
    let mut seq = 1;
    let mut last = h;
    let mut last_img = Vec::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while last.control_seq != 41 {
        assert!(
            std::time::Instant::now() < deadline,
            "the last edit never reached a frame"
        );
        if seq < 41 {
            seq += 1;
            let (index, rgb) = (
                seq % 30 + 1,
                [
                    seq as f32 * 0.01,
                    0.5,
                    if seq % 7 == 0 { 0.0 } else { 0.25 },
                ],
            );
            if seq % 7 == 0 {
                // A removal among the edits (all-zero RGB).
                lighting.remove(&index);
                send(&mut ws, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": index, "rgb": [0, 0, 0]}]})).await;
            } else {
                lighting.insert(index, rgb);
                send(&mut ws, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": index, "rgb": rgb}]})).await;
            }
        }
        match tokio::time::timeout(Duration::from_millis(10), ws.next()).await {
            Err(_) => continue,
            Ok(m) => match m.unwrap().unwrap() {
                Message::Binary(b) => {
                    let (h, img) = FrameHeader::decode(&b).unwrap();
                    assert!(
                        h.control_seq >= last.control_seq,
                        "frames reflect edits in order"
                    );
                    send(&mut ws, json!({"type": "ack", "frame": h.frame})).await;
                    last = h;
                    last_img = img.to_vec();
                }
                Message::Text(t) => panic!("no edit is refused or dropped: {t}"),
                _ => {}
            },
        }
    }
    let deferred = common::metric(&addr, "relight_session_updates_deferred_total").await;
    let coalesced = common::metric(&addr, "relight_session_updates_coalesced_total").await;
    assert!(
        deferred > 0 && coalesced > 0,
        "the limit held {deferred} edits and merged {coalesced}"
    );
    // The frame that reflects the last edit is the frame of the whole lighting set at once.
    let terms: Vec<Value> = lighting
        .iter()
        .map(|(i, rgb)| json!({"index": i, "rgb": rgb}))
        .collect();
    let mut fresh = connect(&url).await;
    hello(&mut fresh).await;
    send(&mut fresh, json!({"type": "set_lighting", "seq": 1, "lighting": {"kind": "coefficients", "lighting": {"resolution": 8, "terms": terms}}})).await;
    let (_, full) = expect_frame(&mut fresh).await;
    assert!(last_img == full, "the last frame shows every edit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_sessions_frames_go_to_the_background_and_a_steady_ones_do_not() {
    // 50 updates a second: a session sending more than that for a tenth of a second floods.
    let state = common::plane_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        max_messages_per_second: 50,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let background = || common::metric(&addr, "relight_background_frames_total");

    // Steady: an edit every 50 ms (20 a second), each frame acked.
    let mut steady = connect(&url).await;
    hello(&mut steady).await;
    for seq in 1..=8u32 {
        send(&mut steady, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": seq, "rgb": [1.0, 1.0, 1.0]}]})).await;
        let (h, _) = acked_frame(&mut steady).await;
        assert_eq!(h.control_seq, seq);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(
        background().await,
        0,
        "a steady session's frames are interactive"
    );

    // A flood: 200 edits back to back, frames acked as they come; every edit still reaches a frame.
    let mut flood = connect(&url).await;
    hello(&mut flood).await;
    for seq in 1..=200u32 {
        send(&mut flood, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": seq % 50, "rgb": [0.5, 1.0, 1.0]}]})).await;
    }
    let mut last = acked_frame(&mut flood).await.0;
    while last.control_seq != 200 {
        last = acked_frame(&mut flood).await.0;
    }
    let flooded = background().await;
    assert!(flooded > 0, "the flood's frames ran in the background");

    // A second after the flood, the same session's edits are interactive again, and the steady
    // session's never left.
    tokio::time::sleep(Duration::from_millis(1100)).await;
    send(&mut flood, json!({"type": "update_lighting", "seq": 201, "resolution": 8, "changes": [{"index": 1, "rgb": [0.0, 0.0, 0.0]}]})).await;
    assert_eq!(acked_frame(&mut flood).await.0.control_seq, 201);
    send(&mut steady, json!({"type": "update_lighting", "seq": 9, "resolution": 8, "changes": [{"index": 9, "rgb": [1.0, 1.0, 1.0]}]})).await;
    assert_eq!(acked_frame(&mut steady).await.0.control_seq, 9);
    assert_eq!(background().await, flooded);
}

/// A session whose own message took the server a while (a material's first use: its reflection
/// parameterization is integrated, about half a second) does not flood: what its steady client
/// sent meanwhile waited in the socket and arrives at once, but at the client's own pace it was
/// under the update limit, so its frames stay interactive and every edit reaches one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn edits_that_waited_for_a_slow_message_are_not_a_flood() {
    let state = Arc::new(common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        max_messages_per_second: 50,
        ..Limits::default()
    }));
    let addr = common::spawn(state.clone()).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 1, "mode": "triple"}),
    )
    .await;
    assert_eq!(acked_frame(&mut ws).await.0.control_seq, 1);
    // The material is new to the server; 20 edits a second follow it for a second, unread while
    // the server integrates the material.
    let started = std::time::Instant::now();
    send(&mut ws, json!({"type": "set_material", "seq": 2, "material": {"m": {"type": "rough_conductor", "alpha": 0.6}}})).await;
    for seq in 3..=22u32 {
        tokio::time::sleep(Duration::from_millis(50)).await;
        send(&mut ws, json!({"type": "update_lighting", "seq": seq, "resolution": 8, "changes": [{"index": seq, "rgb": [1.0, 1.0, 1.0]}]})).await;
    }
    let mut last = acked_frame(&mut ws).await.0;
    while last.control_seq != 22 {
        last = acked_frame(&mut ws).await.0;
    }
    assert!(
        started.elapsed() > Duration::from_millis(1000),
        "the edits were sent over a second"
    );
    assert_eq!(
        common::metric(&addr, "relight_background_frames_total").await,
        0,
        "a steady session's frames are interactive"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_gone_mid_frame_free_their_sessions_within_a_second() {
    let state = common::plane_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    // Five clients ask for a frame and vanish while it renders, without a close handshake.
    for seq in 1..=5u32 {
        let mut ws = connect(&url).await;
        hello(&mut ws).await;
        send(&mut ws, json!({"type": "set_lighting", "seq": seq, "lighting": {"kind": "environment", "name": "sunset", "terms": 300}})).await;
        drop(ws);
    }
    let gone = std::time::Instant::now();
    while common::metric(&addr, "relight_sessions").await != 0 {
        assert!(
            gone.elapsed() < Duration::from_secs(1),
            "sessions still open a second later"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Nothing they kept between frames is still counted.
    assert_eq!(
        common::metric(&addr, "relight_session_cache_bytes").await,
        0
    );
    // The server serves the next client as before, and counts the visibility its frame keeps
    // (the default camera's 64² or more, four samples: at least a coverage value a pixel).
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(&mut ws, json!({"type": "set_lighting", "seq": 1, "lighting": {"kind": "environment", "name": "sunset", "terms": 300}})).await;
    let (header, _) = expect_frame(&mut ws).await;
    assert_eq!(header.control_seq, 1);
    let kept = common::metric(&addr, "relight_session_cache_bytes").await;
    let pixels = u64::from(header.width * header.height);
    assert!(kept >= 4 * pixels, "{kept} bytes for {pixels} pixels");
    drop(ws);
    let gone = std::time::Instant::now();
    while common::metric(&addr, "relight_session_cache_bytes").await != 0 {
        assert!(gone.elapsed() < Duration::from_secs(1), "still counted");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_scene_is_refused_before_upgrade() {
    let url = start().await.replace("/plane/", "/nope/");
    let err = tokio_tungstenite::connect_async(&url).await.unwrap_err();
    match err {
        tokio_tungstenite::tungstenite::Error::Http(resp) => assert_eq!(resp.status(), 404),
        e => panic!("unexpected {e}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_sessions_with_a_reason() {
    let state = Arc::new(common::plane_state(Limits::default()));
    let (addr, stop, task) = common::spawn_stoppable(state).await;
    let mut ws = connect(&format!("ws://{addr}/v1/scenes/plane/stream")).await;
    hello(&mut ws).await;
    stop.send(()).unwrap();
    let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    match m {
        Message::Close(Some(frame)) => {
            assert_eq!(u16::from(frame.code), 1001);
            assert_eq!(frame.reason.as_str(), "server shutting down");
        }
        other => panic!("expected a close frame, got {other:?}"),
    }
    drop(ws);
    tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .expect("server stops")
        .unwrap()
        .unwrap();
}

/// The triple mode in a session: `set_mode` and `set_material` re-render; a view change after a
/// lighting change (the cached path) gives the frame a fresh session renders in one go; bad modes
/// and materials get their codes and the session goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn triple_mode_sessions_swap_materials_and_reuse_their_cache() {
    let state = Arc::new(common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    }));
    let addr = common::spawn(state.clone()).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let lighting = json!({"kind": "environment", "name": "sunset", "terms": 64});
    let material = json!({"m": {"type": "rough_conductor", "alpha": 0.1}});
    let view = json!({"kind": "camera", "camera": {"origin": [1.5, 1.2, 1.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 50, "width": 64, "height": 48}});

    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 1, "lighting": lighting}),
    )
    .await;
    let (_, wavelet) = acked_frame(&mut ws).await;
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 2, "mode": "triple"}),
    )
    .await;
    let (h, lambertian) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 2);
    send(
        &mut ws,
        json!({"type": "set_material", "seq": 3, "material": material}),
    )
    .await;
    let (h, glossy) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 3);
    assert_ne!(glossy, lambertian, "the swapped material shows");
    send(&mut ws, json!({"type": "set_material", "seq": 4, "material": {"m": {"type": "rough_conductor", "alpha": 0.22}}})).await;
    expect_error(&mut ws, "material_parameter_out_of_range").await;
    send(&mut ws, json!({"type": "set_material", "seq": 5, "material": {"ground": {"type": "lambertian", "albedo": [1, 1, 1]}}})).await;
    expect_error(&mut ws, "unknown_material").await;
    // A view change: the lighting products of the previous frame are reused.
    send(&mut ws, json!({"type": "set_view", "seq": 6, "view": view})).await;
    let (h, moved) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 6);

    let mut fresh = connect(&url).await;
    hello(&mut fresh).await;
    send(
        &mut fresh,
        json!({"type": "set_mode", "seq": 1, "mode": "triple"}),
    )
    .await;
    send(
        &mut fresh,
        json!({"type": "set_material", "seq": 2, "material": material}),
    )
    .await;
    send(
        &mut fresh,
        json!({"type": "set_view", "seq": 3, "view": view}),
    )
    .await;
    send(
        &mut fresh,
        json!({"type": "set_lighting", "seq": 4, "lighting": lighting}),
    )
    .await;
    let mut direct = acked_frame(&mut fresh).await;
    while direct.0.control_seq != 4 {
        direct = acked_frame(&mut fresh).await;
    }
    let direct = direct.1;
    assert_eq!(moved, direct, "the cached view change equals a fresh frame");

    // A lighting change under a still camera that sees a corner of the floor: the session
    // evaluates only the vertices its cached view reads, and its frame is a single request's.
    let corner = json!({"kind": "camera", "camera": {"origin": [1.6, 0.5, 1.6], "target": [0.7, 0, 0.7], "up": [0, 1, 0], "fov_x_deg": 30, "width": 64, "height": 48}});
    send(
        &mut ws,
        json!({"type": "set_view", "seq": 7, "view": corner}),
    )
    .await;
    let (h, _) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 7);
    let turned = json!({"kind": "environment", "name": "studio", "rotation_deg": 50, "terms": 48});
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 8, "lighting": turned}),
    )
    .await;
    let (h, still) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 8);
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let mode = scene
        .frame_mode(Some("triple"), Some(&material), &state.families, None)
        .unwrap();
    let single = relight_server::render::render_encoded(
        &scene,
        &mode,
        &serde_json::from_value(turned).unwrap(),
        Some(&serde_json::from_value(corner).unwrap()),
        &Default::default(),
        &state.environments,
        &state.limits.frame(),
    )
    .unwrap();
    assert_eq!(
        still, single.bytes,
        "the still camera's frame is a single request's"
    );

    // Back to the wavelet mode: the first frame again, and materials are refused there.
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 9, "mode": "wavelet"}),
    )
    .await;
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 10, "lighting": lighting}),
    )
    .await;
    send(
        &mut ws,
        json!({"type": "set_view", "seq": 11, "view": {"kind": "preset", "name": "top"}}),
    )
    .await;
    let mut last = acked_frame(&mut ws).await;
    while last.0.control_seq != 11 {
        last = acked_frame(&mut ws).await;
    }
    assert_eq!(last.1, wavelet);
    send(
        &mut ws,
        json!({"type": "set_material", "seq": 12, "material": material}),
    )
    .await;
    expect_error(&mut ws, "unsupported_for_mode").await;

    let mut flat = connect(&format!("ws://{addr}/v1/scenes/flat/stream")).await;
    send(&mut flat, json!({"type": "hello", "protocol_version": 1})).await;
    let _welcome = recv(&mut flat).await;
    send(
        &mut flat,
        json!({"type": "set_mode", "seq": 1, "mode": "triple"}),
    )
    .await;
    expect_error(&mut flat, "mode_not_baked").await;
}

/// A scene baked without the wavelet mode (its triple-product file alone): a session opens in its
/// first mode, whose frame is the triple mode's frame of the same scene served with its wavelet
/// file, byte for byte; the wavelet mode is refused as not baked, and the session goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_of_a_scene_without_the_wavelet_mode_opens_in_its_first_mode() {
    let state = common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    });
    state
        .insert_modes(
            "solo",
            relight_server::render::ModeFiles::triple(common::plane_triple_transport()),
        )
        .unwrap();
    let addr = common::spawn(Arc::new(state)).await;
    let lighting = json!({"kind": "environment", "name": "sunset", "terms": 64});

    let mut solo = connect(&format!("ws://{addr}/v1/scenes/solo/stream")).await;
    send(&mut solo, json!({"type": "hello", "protocol_version": 1})).await;
    match recv(&mut solo).await {
        Incoming::Text(ServerMessage::Welcome { scene, .. }) => {
            assert_eq!(
                (scene.id.as_str(), scene.modes),
                ("solo", vec!["triple".to_string()])
            );
        }
        _ => panic!("expected welcome"),
    }
    send(
        &mut solo,
        json!({"type": "set_lighting", "seq": 1, "lighting": lighting}),
    )
    .await;
    let (_, first) = acked_frame(&mut solo).await;

    let mut plane = connect(&format!("ws://{addr}/v1/scenes/plane/stream")).await;
    hello(&mut plane).await;
    send(
        &mut plane,
        json!({"type": "set_mode", "seq": 1, "mode": "triple"}),
    )
    .await;
    send(
        &mut plane,
        json!({"type": "set_lighting", "seq": 2, "lighting": lighting}),
    )
    .await;
    let mut last = acked_frame(&mut plane).await;
    while last.0.control_seq != 2 {
        last = acked_frame(&mut plane).await;
    }
    assert_eq!(
        first, last.1,
        "the triple frame, with or without the wavelet file"
    );

    send(
        &mut solo,
        json!({"type": "set_mode", "seq": 2, "mode": "wavelet"}),
    )
    .await;
    expect_error(&mut solo, "mode_not_baked").await;
    send(
        &mut solo,
        json!({"type": "set_view", "seq": 3, "view": {"kind": "camera", "camera": {"origin": [1.5, 1.2, 1.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 50, "width": 64, "height": 48}}}),
    )
    .await;
    let (h, moved) = acked_frame(&mut solo).await;
    assert_eq!(h.control_seq, 3);
    assert_ne!(moved, first);
}

/// The SH mode in a session: a named environment lights it in full (the frame a single request
/// gives), a Haar delta switches it to the projection of the session's Haar lighting, SH
/// coefficients light it directly, and a bad SH message gets its code while the session goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sh_mode_sessions_take_every_lighting_form() {
    use relight_server::render::render_encoded;
    let state = Arc::new(common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    }));
    let addr = common::spawn(state.clone()).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let lighting =
        json!({"kind": "environment", "name": "studio", "rotation_deg": 30, "terms": 64});
    let (mut ws, first) = sh_session(&url, &lighting).await;
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let mode = scene
        .frame_mode(Some("sh"), None, &state.families, None)
        .unwrap();
    let single = render_encoded(
        &scene,
        &mode,
        &serde_json::from_value(lighting.clone()).unwrap(),
        None,
        &Default::default(),
        &state.environments,
        &state.limits.frame(),
    )
    .unwrap();
    assert_eq!(first, single.bytes, "the session's frame is the request's");

    send(&mut ws, json!({"type": "update_lighting", "seq": 3, "resolution": 8, "changes": [{"index": 0, "rgb": [40.0, 40.0, 40.0]}]})).await;
    let (h, brighter) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 3);
    assert_ne!(brighter, first);

    let mut coefficients = vec![[0.0f32; 3]; 9];
    coefficients[0] = [2.0, 2.0, 2.0];
    send(&mut ws, json!({"type": "set_lighting", "seq": 4, "lighting": {"kind": "sh", "lighting": {"order": 2, "coefficients": coefficients}}})).await;
    let (h, _) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 4);
    send(&mut ws, json!({"type": "set_lighting", "seq": 5, "lighting": {"kind": "sh", "lighting": {"order": 2, "coefficients": [[1, 1, 1]]}}})).await;
    expect_error(&mut ws, "sh_length_mismatch").await;
    send(&mut ws, json!({"type": "set_lighting", "seq": 6, "lighting": {"kind": "sh", "lighting": {"order": 40, "coefficients": []}}})).await;
    expect_error(&mut ws, "unsupported_sh_order").await;
    send(
        &mut ws,
        json!({"type": "set_view", "seq": 7, "view": {"kind": "preset", "name": "top"}}),
    )
    .await;
    let (h, lambertian) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 7, "the session goes on");
    // The scene has glossy matrices: a material swaps in, and a bad one gets its code.
    send(&mut ws, json!({"type": "set_material", "seq": 8, "material": {"m": {"type": "phong", "exponent": 8}}})).await;
    let (h, glossy) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 8);
    assert_ne!(glossy, lambertian);
    send(&mut ws, json!({"type": "set_material", "seq": 9, "material": {"wall": {"type": "phong", "exponent": 8}}})).await;
    expect_error(&mut ws, "unknown_material").await;
}

/// SH coefficients in a session keep what every other use needs: the SH mode's frame is the one a
/// request gives (the backdrop shown), another mode then renders their Haar form as a request for
/// that mode does, and a Haar delta applies on top of that form. (Their Haar form is made only
/// when one of these asks for it.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sh_coefficients_give_every_mode_and_delta_the_requests_frame() {
    use relight_server::render::{render_encoded, sh_on_cubemap};
    let state = Arc::new(common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        max_terms: 384,
        ..Limits::default()
    }));
    let addr = common::spawn(state.clone()).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let mut coefficients = vec![[0.0f32; 3]; 9];
    coefficients[0] = [3.0, 3.0, 3.2];
    coefficients[2] = [1.0, 0.9, 0.8];
    coefficients[3] = [0.6, 0.5, 0.2];
    let sh = json!({"kind": "sh", "lighting": {"order": 2, "coefficients": coefficients}, "backdrop": {"name": "sunset", "rotation_deg": 20}});
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let single = |mode: &str, lighting: &Value| {
        let mode = scene
            .frame_mode(Some(mode), None, &state.families, None)
            .unwrap();
        render_encoded(
            &scene,
            &mode,
            &serde_json::from_value(lighting.clone()).unwrap(),
            None,
            &Default::default(),
            &state.environments,
            &state.limits.frame(),
        )
        .unwrap()
        .bytes
    };
    let (mut ws, first) = sh_session(&url, &sh).await;
    assert_eq!(first, single("sh", &sh), "the SH mode");
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 3, "mode": "wavelet"}),
    )
    .await;
    assert_eq!(
        frame_for(&mut ws, 3).await,
        single("wavelet", &sh),
        "the wavelet mode"
    );

    // A delta on the Haar form, back in the SH mode (which then projects the Haar lighting).
    send(&mut ws, json!({"type": "set_mode", "seq": 4, "mode": "sh"})).await;
    send(&mut ws, json!({"type": "update_lighting", "seq": 5, "resolution": 8, "changes": [{"index": 7, "rgb": [2.0, 1.0, 0.5]}]})).await;
    let layout = scene.file.transport.layout;
    let mut haar = sh_on_cubemap(
        &serde_json::from_value(sh["lighting"].clone()).unwrap(),
        layout,
    );
    haar.terms[7].rgb = [2.0, 1.0, 0.5];
    assert_eq!(haar.terms[7].index, 7);
    let edited = json!({"kind": "coefficients", "lighting": haar, "backdrop": sh["backdrop"]});
    assert_eq!(
        frame_for(&mut ws, 5).await,
        single("sh", &edited),
        "the delta"
    );

    // An unknown backdrop is refused with its code, and the session goes on as it was.
    let unknown =
        json!({"kind": "sh", "lighting": sh["lighting"], "backdrop": {"name": "nowhere"}});
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 6, "lighting": unknown}),
    )
    .await;
    expect_error(&mut ws, "unknown_environment").await;
    send(
        &mut ws,
        json!({"type": "set_view", "seq": 7, "view": {"kind": "preset", "name": "top"}}),
    )
    .await;
    let view = json!({"kind": "preset", "name": "top"});
    let mode = scene
        .frame_mode(Some("sh"), None, &state.families, None)
        .unwrap();
    let top = render_encoded(
        &scene,
        &mode,
        &serde_json::from_value(edited.clone()).unwrap(),
        Some(&serde_json::from_value(view).unwrap()),
        &Default::default(),
        &state.environments,
        &state.limits.frame(),
    )
    .unwrap();
    assert_eq!(
        frame_for(&mut ws, 7).await,
        top.bytes,
        "the session went on"
    );
}

/// The in–out mode in a session: a view change after a lighting change (the cheap path: the
/// factor light is kept) gives the frame a fresh session renders in one go; a material the baked
/// factors cannot hold gets its code and the session goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inout_mode_sessions_keep_the_lighting_across_views() {
    let state = common::triple_state(Limits {
        render_workers: 2,
        max_in_flight: 2,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let lighting = json!({"kind": "environment", "name": "sunset", "terms": 64});
    let view = json!({"kind": "camera", "camera": {"origin": [1.5, 1.2, 1.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 50, "width": 64, "height": 48}});
    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(
        &mut ws,
        json!({"type": "set_mode", "seq": 1, "mode": "inout"}),
    )
    .await;
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 2, "lighting": lighting}),
    )
    .await;
    let mut frame = acked_frame(&mut ws).await;
    while frame.0.control_seq != 2 {
        frame = acked_frame(&mut ws).await;
    }
    send(&mut ws, json!({"type": "set_view", "seq": 3, "view": view})).await;
    let (h, moved) = acked_frame(&mut ws).await;
    assert_eq!(h.control_seq, 3);
    assert_ne!(moved, frame.1);
    send(&mut ws, json!({"type": "set_material", "seq": 4, "material": {"m": {"type": "phong", "exponent": 50}}})).await;
    expect_error(&mut ws, "material_not_representable").await;

    let mut fresh = connect(&url).await;
    hello(&mut fresh).await;
    send(
        &mut fresh,
        json!({"type": "set_mode", "seq": 1, "mode": "inout"}),
    )
    .await;
    send(
        &mut fresh,
        json!({"type": "set_view", "seq": 2, "view": view}),
    )
    .await;
    send(
        &mut fresh,
        json!({"type": "set_lighting", "seq": 3, "lighting": lighting}),
    )
    .await;
    let mut direct = acked_frame(&mut fresh).await;
    while direct.0.control_seq != 3 {
        direct = acked_frame(&mut fresh).await;
    }
    assert_eq!(
        moved, direct.1,
        "the cached view change equals a fresh frame"
    );
}

/// A session in the SH mode (`set_mode` seq 1) lit by `lighting` (`set_lighting` seq 2), and the
/// first frame that reflects both.
async fn sh_session(url: &str, lighting: &Value) -> (Socket, Vec<u8>) {
    let mut ws = connect(url).await;
    hello(&mut ws).await;
    send(&mut ws, json!({"type": "set_mode", "seq": 1, "mode": "sh"})).await;
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 2, "lighting": lighting}),
    )
    .await;
    let frame = frame_for(&mut ws, 2).await;
    (ws, frame)
}

/// The first frame that reflects control message `seq` (earlier ones acknowledged and skipped).
async fn frame_for(ws: &mut Socket, seq: u32) -> Vec<u8> {
    loop {
        let (h, img) = acked_frame(ws).await;
        if h.control_seq >= seq {
            assert_eq!(h.control_seq, seq);
            return img;
        }
    }
}

/// The first frame that reflects control message `seq` (earlier ones acknowledged and skipped),
/// decoded from EXR: its radiance and coverage.
async fn exr_frame_for(ws: &mut Socket, seq: u32) -> relight_server::raster::Frame {
    relight_server::encode::decode_exr(&frame_for(ws, seq).await).unwrap()
}

/// `set_backdrop` shows an environment's full map behind coefficient lighting: where no surface
/// covers a pixel, the frame is the one a session lit by that environment by name shows (same
/// rotation and exposure), and where one does, the lighting's own; `null` brings back what the
/// coefficients reconstruct, and a later `set_lighting` replaces the backdrop. Bad backdrops have
/// their own codes and leave the session as it was.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_backdrop_shows_the_full_environment_behind_coefficient_lighting() {
    let url = start().await;
    let exr = json!({"type": "set_output", "seq": 1, "output": {"format": "exr"}});
    let backdrop = json!({"name": "sunset", "rotation_deg": 30.0, "exposure_ev": 0.5});
    // By name: the full map behind the scene.
    let mut named = connect(&url).await;
    hello(&mut named).await;
    send(&mut named, exr.clone()).await;
    send(&mut named, json!({"type": "set_lighting", "seq": 2, "lighting": {"kind": "environment", "name": "sunset", "rotation_deg": 30.0, "exposure_ev": 0.5, "terms": 64}})).await;
    let by_name = exr_frame_for(&mut named, 2).await;

    let mut ws = connect(&url).await;
    hello(&mut ws).await;
    send(&mut ws, exr).await;
    let lighting = coefficients(&[(0, 1.0), (70, 0.5), (200, 2.0)]);
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 2, "lighting": lighting}),
    )
    .await;
    let approximation = exr_frame_for(&mut ws, 2).await;
    send(
        &mut ws,
        json!({"type": "set_backdrop", "seq": 3, "backdrop": backdrop}),
    )
    .await;
    let with_backdrop = exr_frame_for(&mut ws, 3).await;
    send(&mut ws, json!({"type": "set_output", "seq": 4, "output": {"format": "exr", "background": "transparent"}})).await;
    let coverage = exr_frame_for(&mut ws, 4).await.alpha;
    let (mut open, mut covered) = (0, 0);
    for (p, &a) in coverage.iter().enumerate() {
        if a == 0.0 {
            open += 1;
            assert_eq!(with_backdrop.rgb[p], by_name.rgb[p], "open pixel {p}");
        } else if a == 1.0 {
            covered += 1;
            assert_eq!(
                with_backdrop.rgb[p], approximation.rgb[p],
                "covered pixel {p}"
            );
        }
    }
    assert!(
        open > 100 && covered > 100,
        "{open} open, {covered} covered pixels"
    );
    // The map is not what three coefficients reconstruct.
    assert_ne!(with_backdrop.rgb, approximation.rgb);

    // Refused, each with its code; the session keeps its backdrop.
    send(
        &mut ws,
        json!({"type": "set_output", "seq": 5, "output": {"format": "exr"}}),
    )
    .await;
    assert_eq!(exr_frame_for(&mut ws, 5).await, with_backdrop);
    send(
        &mut ws,
        json!({"type": "set_backdrop", "seq": 6, "backdrop": {"name": "nowhere"}}),
    )
    .await;
    expect_error(&mut ws, "unknown_environment").await;
    send(&mut ws, json!({"type": "set_backdrop", "seq": 7, "backdrop": {"name": "sunset", "exposure_ev": 100.0}})).await;
    expect_error(&mut ws, "invalid_environment_parameters").await;
    send_raw(
        &mut ws,
        json!({"type": "set_backdrop", "seq": 8, "backdrop": {"name": "sunset", "turn": 1}}),
    )
    .await;
    expect_error(&mut ws, "invalid_message").await;
    // None: the approximation again.
    send(
        &mut ws,
        json!({"type": "set_backdrop", "seq": 9, "backdrop": null}),
    )
    .await;
    assert_eq!(exr_frame_for(&mut ws, 9).await, approximation);
    // A new lighting replaces the backdrop: coefficients bring none.
    send(
        &mut ws,
        json!({"type": "set_backdrop", "seq": 10, "backdrop": backdrop}),
    )
    .await;
    assert_eq!(exr_frame_for(&mut ws, 10).await, with_backdrop);
    send(
        &mut ws,
        json!({"type": "set_lighting", "seq": 11, "lighting": lighting}),
    )
    .await;
    assert_eq!(exr_frame_for(&mut ws, 11).await, approximation);
}

#[test]
fn the_document_refuses_the_messages_the_protocol_refuses() {
    use protocol::stream::ControlMessage;
    let contract = common::contract::served();
    let refused = |schema: &str, v: &Value| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            contract.check_component(schema, v)
        }))
        .is_err()
    };
    for bad in [
        json!({"type": "levitate", "seq": 1}),
        json!({"type": "ack"}),
        json!({"type": "set_mode", "seq": 1, "mode": "sh", "extra": 1}),
        json!({"type": "update_lighting", "seq": 1, "resolution": 8, "changes": [{"index": 1}]}),
    ] {
        assert!(serde_json::from_value::<ControlMessage>(bad.clone()).is_err());
        assert!(refused("ControlMessage", &bad), "{bad}");
    }
    for bad in [
        json!({"type": "error", "code": "x"}),
        json!({"type": "welcome", "max_in_flight": 2}),
        json!({"type": "frame"}),
    ] {
        assert!(serde_json::from_value::<ServerMessage>(bad.clone()).is_err());
        assert!(refused("ServerMessage", &bad), "{bad}");
    }
    // And accepts what the protocol accepts.
    let ok = json!({"type": "error", "code": "x", "message": "y", "seq": null});
    assert!(serde_json::from_value::<ServerMessage>(ok.clone()).is_ok());
    assert!(!refused("ServerMessage", &ok));
}
