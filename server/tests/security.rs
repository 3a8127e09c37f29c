//! API keys, origins, rate limits and the admin API, over real HTTP and WebSocket connections.

mod common;

use std::sync::Arc;
use std::time::Duration;

use relight_server::auth::Auth;
use relight_server::http::{AppState, Limits};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

use common::contract::{SendChecked, WsChecked};

const KEYS: &str = r#"
[[keys]]
name = "viewer"
token = "viewer-token-0123456789"
scopes = ["render"]
scenes = ["plane"]
max_sessions = 1
[[keys]]
name = "ops"
token = "ops-token-0123456789abc"
scopes = ["render", "upload", "admin"]
"#;

const VIEWER: &str = "viewer-token-0123456789";
const OPS: &str = "ops-token-0123456789abc";

async fn keyed_server(dir: Option<std::path::PathBuf>) -> (String, Arc<AppState>) {
    let mut state = common::plane_state(Limits {
        max_messages_per_second: 5,
        ..Limits::default()
    });
    state.auth = Some(Auth::parse(KEYS).unwrap());
    state.scenes_dir = dir;
    let state = Arc::new(state);
    (common::spawn(state.clone()).await, state)
}

async fn code(r: reqwest::Response) -> (u16, String) {
    let status = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    (status, v["code"].as_str().unwrap_or_default().to_string())
}

fn render_body() -> String {
    json!({"lighting": {"kind": "environment", "name": "sunset", "terms": 20}}).to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_requests_need_a_key_with_the_right_scope() {
    let (addr, _) = keyed_server(None).await;
    let c = reqwest::Client::new();
    let url = |p: &str| format!("http://{addr}{p}");
    // Health stays open for probes.
    assert_eq!(
        c.get(url("/healthz")).checked().await.unwrap().status(),
        200
    );
    assert_eq!(
        code(c.get(url("/v1/scenes")).checked().await.unwrap()).await,
        (401, "unauthorized".into())
    );
    assert_eq!(
        code(
            c.get(url("/v1/scenes"))
                .bearer_auth("wrong-token-0123456789")
                .checked()
                .await
                .unwrap()
        )
        .await,
        (401, "unauthorized".into())
    );
    let list: Vec<Value> = c
        .get(url("/v1/scenes"))
        .bearer_auth(VIEWER)
        .checked()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(list.len(), 1);
    let render = |token: &'static str| {
        c.post(url("/v1/scenes/plane/render"))
            .bearer_auth(token)
            .body(render_body())
            .checked()
    };
    assert_eq!(render(VIEWER).await.unwrap().status(), 200);
    assert_eq!(
        code(
            c.post(url("/v1/scenes/plane/render"))
                .body(render_body())
                .checked()
                .await
                .unwrap()
        )
        .await,
        (401, "unauthorized".into())
    );
    // Scope: the viewer may not upload or administer.
    assert_eq!(
        code(
            c.post(url("/v1/environments"))
                .bearer_auth(VIEWER)
                .body(vec![0u8; 16])
                .checked()
                .await
                .unwrap()
        )
        .await,
        (403, "forbidden".into())
    );
    assert_eq!(
        code(
            c.delete(url("/v1/admin/scenes/plane"))
                .bearer_auth(VIEWER)
                .checked()
                .await
                .unwrap()
        )
        .await,
        (403, "forbidden".into())
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_hello_checks_the_key_the_quota_and_the_origin() {
    let (addr, _) = keyed_server(None).await;
    let url = format!("ws://{addr}/v1/scenes/plane/stream");
    let hello = |token: &str| json!({"type": "hello", "protocol_version": 1, "token": token});

    // A wrong token: an error, then the server closes the session.
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    ws.send_checked(hello("nope-nope-nope-nope")).await.unwrap();
    let m = ws.next_checked().await.unwrap().unwrap();
    assert!(m.to_text().unwrap().contains("unauthorized"), "{m:?}");
    let closed = tokio::time::timeout(Duration::from_secs(5), ws.next_checked())
        .await
        .unwrap();
    assert!(
        matches!(closed, Some(Ok(Message::Close(_))) | None),
        "{closed:?}"
    );

    // The viewer's quota is one session.
    let (mut a, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    a.send_checked(hello(VIEWER)).await.unwrap();
    assert!(a
        .next_checked()
        .await
        .unwrap()
        .unwrap()
        .to_text()
        .unwrap()
        .contains("welcome"));
    let (mut b, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    b.send_checked(hello(VIEWER)).await.unwrap();
    assert!(b
        .next_checked()
        .await
        .unwrap()
        .unwrap()
        .to_text()
        .unwrap()
        .contains("too_many_sessions"));
    // A script that authenticates on the upgrade itself gets HTTP 429 while the quota is full.
    let mut req = url.as_str().into_client_request().unwrap();
    req.headers_mut()
        .insert("authorization", format!("Bearer {VIEWER}").parse().unwrap());
    match tokio_tungstenite::connect_async(req).await.unwrap_err() {
        tokio_tungstenite::tungstenite::Error::Http(resp) => assert_eq!(resp.status(), 429),
        e => panic!("unexpected {e}"),
    }
    // Closing the first frees the slot, once the server has seen the close (on a loaded machine
    // that can take a while, so the new session retries for up to ten seconds).
    a.close(None).await.unwrap();
    while let Some(Ok(_)) = a.next_checked().await {}
    drop(a);
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let mut c = loop {
        let (mut c, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
        c.send_checked(hello(VIEWER)).await.unwrap();
        let reply = c.next_checked().await.unwrap().unwrap();
        let reply = reply.to_text().unwrap();
        if reply.contains("welcome") {
            break c;
        }
        assert!(
            reply.contains("too_many_sessions") && std::time::Instant::now() < deadline,
            "{reply}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };

    // Rate limit: 5 updates a second with bursts of 10. A flood of 30 is held back, not refused:
    // no message gets an error, and a frame reflects the last one.
    for seq in 0..30 {
        c.send_checked(json!({"type": "set_mode", "seq": seq, "mode": "wavelet"}))
            .await
            .unwrap();
    }
    loop {
        let m = tokio::time::timeout(Duration::from_secs(20), c.next_checked())
            .await
            .expect("a frame for the flood's last message")
            .unwrap()
            .unwrap();
        match m {
            Message::Binary(b) => {
                let (h, _) = protocol::stream::FrameHeader::decode(&b).unwrap();
                c.send_checked(json!({"type": "ack", "frame": h.frame}))
                    .await
                    .unwrap();
                if h.control_seq == 29 {
                    break;
                }
            }
            Message::Text(t) => panic!("no message of the flood is refused: {t}"),
            _ => {}
        }
    }

    // A foreign Origin is refused before the upgrade.
    let mut req = url.as_str().into_client_request().unwrap();
    req.headers_mut()
        .insert("origin", "https://evil.example".parse().unwrap());
    match tokio_tungstenite::connect_async(req).await.unwrap_err() {
        tokio_tungstenite::tungstenite::Error::Http(resp) => assert_eq!(resp.status(), 403),
        e => panic!("unexpected {e}"),
    }
    let mut req = url.as_str().into_client_request().unwrap();
    req.headers_mut()
        .insert("origin", "http://localhost:5173".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scenes_load_and_unload_while_another_streams() {
    let dir = std::env::temp_dir().join(format!("relight-admin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    common::plane_transport()
        .write(&dir.join("second.rlt"))
        .unwrap();
    std::fs::write(dir.join("broken.rlt"), b"RLTRANS\0 nope").unwrap();
    // Scenes baked without the wavelet mode: one whole, one damaged.
    common::plane_triple_transport()
        .write(&dir.join("solo.triple.rlt"))
        .unwrap();
    std::fs::write(dir.join("torn.triple.rlt"), b"RLTRIPL\0 nope").unwrap();
    let (addr, _) = keyed_server(Some(dir.clone())).await;
    let c = reqwest::Client::new();
    let url = |p: &str| format!("http://{addr}{p}");

    // A session streams `plane` throughout.
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/v1/scenes/plane/stream"))
            .await
            .unwrap();
    ws.send_checked(json!({"type": "hello", "protocol_version": 1, "token": OPS}))
        .await
        .unwrap();
    ws.next_checked().await.unwrap().unwrap();
    let frame = |seq: u32| json!({"type": "set_lighting", "seq": seq, "lighting": {"kind": "environment", "name": "city", "terms": 10 + seq}});
    ws.send_checked(frame(1)).await.unwrap();
    assert!(matches!(
        ws.next_checked().await.unwrap().unwrap(),
        Message::Binary(_)
    ));

    let load = |file: &str| {
        c.post(url("/v1/admin/scenes"))
            .bearer_auth(OPS)
            .body(json!({"file": file}).to_string())
            .checked()
    };
    let render = |id: &str| {
        c.post(url(&format!("/v1/scenes/{id}/render")))
            .bearer_auth(OPS)
            .body(render_body())
            .checked()
    };
    let r = load("second.rlt").await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(render("second").await.unwrap().status(), 200);
    // A mode's file beside its wavelet file reloads the scene whole, with that mode.
    common::plane_triple_transport()
        .write(&dir.join("second.triple.rlt"))
        .unwrap();
    for file in ["second.triple.rlt", "second.rlt"] {
        let info: protocol::api::SceneInfo = load(file).await.unwrap().json().await.unwrap();
        assert_eq!(
            (info.id.as_str(), info.modes),
            ("second", vec!["wavelet".to_string(), "triple".to_string()]),
            "{file}"
        );
    }
    assert_eq!(
        code(load("broken.rlt").await.unwrap()).await,
        (422, "invalid_transport".into())
    );
    // A mode's file loads its scene, here from the modes' files alone.
    let r = load("solo.triple.rlt").await.unwrap();
    assert_eq!(r.status(), 200);
    let info: protocol::api::SceneInfo = r.json().await.unwrap();
    assert_eq!(
        (info.id.as_str(), info.modes),
        ("solo", vec!["triple".to_string()])
    );
    assert_eq!(render("solo").await.unwrap().status(), 200);
    assert_eq!(
        code(load("torn.triple.rlt").await.unwrap()).await,
        (422, "invalid_transport".into())
    );
    assert_eq!(
        code(load("absent.triple.rlt").await.unwrap()).await,
        (404, "file_not_found".into())
    );
    assert_eq!(
        code(load("missing.rlt").await.unwrap()).await,
        (404, "file_not_found".into())
    );
    assert_eq!(
        code(load("../etc/passwd").await.unwrap()).await,
        (422, "invalid_file_name".into())
    );

    // Unload the streamed scene: new requests see it gone, the open session keeps streaming.
    assert_eq!(
        c.delete(url("/v1/admin/scenes/plane"))
            .bearer_auth(OPS)
            .checked()
            .await
            .unwrap()
            .status(),
        204
    );
    assert_eq!(
        code(
            c.get(url("/v1/scenes/plane"))
                .bearer_auth(OPS)
                .checked()
                .await
                .unwrap()
        )
        .await,
        (404, "unknown_scene".into())
    );
    assert_eq!(
        code(
            c.delete(url("/v1/admin/scenes/plane"))
                .bearer_auth(OPS)
                .checked()
                .await
                .unwrap()
        )
        .await,
        (404, "unknown_scene".into())
    );
    ws.send_checked(json!({"type": "ack", "frame": 0}))
        .await
        .unwrap();
    ws.send_checked(frame(2)).await.unwrap();
    assert!(matches!(
        ws.next_checked().await.unwrap().unwrap(),
        Message::Binary(_)
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The example key file the Kubernetes base turns into its Secret parses, with the scopes its
/// comments promise (the pods refuse to start on a file that does not).
#[test]
fn the_deployment_example_keys_parse() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/k8s/base/api-keys.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    Auth::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(text.matches("[[keys]]").count(), 3);
    assert!(text.contains(r#"scopes = ["render", "upload", "admin"]"#));
}
