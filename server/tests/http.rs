//! The HTTP API, driven by a real HTTP client against the real server on an ephemeral loopback port.

mod common;

use std::sync::Arc;

use protocol::api::{ImageFormat, LightingSpec, OutputSpec, RenderRequest, SceneInfo};
use protocol::Weighting;
use relight_server::http::{serve, AppState, Limits};
use relight_server::render::{render_encoded, FrameMode, RenderError};
use serde_json::{json, Value};
use std::path::PathBuf;

struct Server {
    base: String,
    state: Arc<AppState>,
    client: reqwest::Client,
    /// Every response a test sees through [`Server::send`] is checked against the document.
    contract: common::contract::Contract,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

fn limits() -> Limits {
    Limits {
        max_body_bytes: 64 * 1024,
        render_workers: 2,
        max_in_flight: 2,
        max_upload_bytes: 1 << 20,
        max_uploads: 4,
        max_terms: 300,
        max_image_side: 128,
        read_timeout: std::time::Duration::from_secs(1),
        ..Limits::default()
    }
}

async fn start() -> Server {
    start_with(common::plane_state(limits())).await
}

async fn start_with(state: AppState) -> Server {
    let state = Arc::new(state);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel();
    let task = tokio::spawn(serve(listener, state.clone(), async {
        let _ = rx.await;
    }));
    let client = reqwest::Client::new();
    let doc: Value = client
        .get(format!("{base}/v1/openapi.json"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    Server {
        base,
        state,
        client,
        contract: common::contract::Contract::new(doc),
        stop: Some(tx),
        task,
    }
}

/// A response read whole and checked against the OpenAPI document, with the parts of
/// `reqwest::Response` the tests use.
struct Reply {
    status: reqwest::StatusCode,
    headers: reqwest::header::HeaderMap,
    body: Vec<u8>,
}

impl Reply {
    fn status(&self) -> reqwest::StatusCode {
        self.status
    }
    fn headers(&self) -> &reqwest::header::HeaderMap {
        &self.headers
    }
    async fn json<T: serde::de::DeserializeOwned>(self) -> serde_json::Result<T> {
        serde_json::from_slice(&self.body)
    }
    async fn bytes(self) -> Result<Vec<u8>, std::convert::Infallible> {
        Ok(self.body)
    }
    async fn text(self) -> Result<String, std::string::FromUtf8Error> {
        String::from_utf8(self.body)
    }
    /// A 200 EXR frame's linear RGB values, channel after channel of each pixel.
    fn exr_rgb(self) -> Vec<f32> {
        assert_eq!(self.status, 200);
        let frame = relight_server::encode::decode_exr(&self.body).unwrap();
        frame.rgb.into_iter().flatten().collect()
    }
}

impl Server {
    async fn post(&self, path: &str, body: impl Into<reqwest::Body>) -> Reply {
        self.send(
            self.client
                .post(format!("{}{path}", self.base))
                .header("content-type", "application/json")
                .body(body),
        )
        .await
    }
    async fn get(&self, path: &str) -> Reply {
        self.send(self.client.get(format!("{}{path}", self.base)))
            .await
    }
    /// Sends `request`, reads the whole response and checks it against the document.
    async fn send(&self, request: reqwest::RequestBuilder) -> Reply {
        let request = request.build().unwrap();
        let (method, path) = (
            request.method().to_string(),
            request.url().path().to_string(),
        );
        let r = self.client.execute(request).await.unwrap();
        let (status, headers) = (r.status(), r.headers().clone());
        let body = r.bytes().await.unwrap().to_vec();
        let content_type = headers
            .get("content-type")
            .map_or("", |v| v.to_str().unwrap());
        self.contract
            .check(&method, &path, status.as_u16(), content_type, &body);
        Reply {
            status,
            headers,
            body,
        }
    }
    async fn stop(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        self.task.await.unwrap().unwrap();
    }
}

/// Status and error code of a failed request.
async fn error(r: Reply) -> (u16, String) {
    let status = r.status().as_u16();
    let body: Value = r.json().await.unwrap();
    assert!(
        body["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{body}"
    );
    (status, body["code"].as_str().unwrap().to_string())
}

fn env_request(format: ImageFormat) -> RenderRequest {
    RenderRequest {
        lighting: LightingSpec::Environment {
            name: "sunset".into(),
            rotation_deg: 30.0,
            exposure_ev: 0.0,
            terms: 100,
            weighting: Weighting::Area,
        },
        view: None,
        output: OutputSpec {
            format,
            exposure_ev: 1.0,
            ..OutputSpec::default()
        },
        material: None,
        mode: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scenes_render_and_errors() {
    let s = start().await;
    assert_eq!(s.get("/healthz").await.text().await.unwrap(), "ok");
    assert_eq!(s.get("/readyz").await.status(), 200);

    let list: Vec<SceneInfo> = s.get("/v1/scenes").await.json().await.unwrap();
    assert_eq!(list.len(), 1);
    assert_eq!(
        (
            list[0].id.as_str(),
            list[0].basis_resolution,
            list[0].receiver_kind.as_str()
        ),
        ("plane", 8, "vertices")
    );
    assert!(list[0].environments.contains(&"sunset".to_string()));
    assert_eq!(list[0].materials["m"]["type"], "lambertian");
    assert!(list[0].modes.contains(&"wavelet".to_string()) && list[0].cameras.contains_key("top"));
    let one: SceneInfo = s.get("/v1/scenes/plane").await.json().await.unwrap();
    assert_eq!(one, list[0]);
    // The box around the floor (2 × 2 at y = 0) and the roof (0.5 × 0.5 at y = 0.6).
    assert_eq!(
        one.bounds,
        Some(protocol::api::Bounds {
            min: [-1.0, 0.0, -1.0],
            max: [1.0, 0.6, 1.0]
        })
    );
    assert_eq!(
        error(s.get("/v1/scenes/nope").await).await,
        (404, "unknown_scene".into())
    );
    assert_eq!(
        error(s.get("/v1/nothing").await).await,
        (404, "not_found".into())
    );
    // Coefficients whose backdrop the server does not hold.
    let unknown_backdrop = json!({"lighting": {"kind": "coefficients", "lighting": {"resolution": 8, "terms": []}, "backdrop": {"name": "nowhere"}}});
    assert_eq!(
        error(
            s.post("/v1/scenes/plane/render", unknown_backdrop.to_string())
                .await
        )
        .await,
        (404, "unknown_environment".into())
    );

    // A render over HTTP is byte-identical to the same request through the shared pipeline (the CLI's).
    for format in [ImageFormat::Png, ImageFormat::Jpeg, ImageFormat::Exr] {
        let req = env_request(format);
        let r = s
            .post("/v1/scenes/plane/render", serde_json::to_vec(&req).unwrap())
            .await;
        assert_eq!(r.status(), 200, "{format:?}");
        assert_eq!(r.headers()["content-type"], format.mime());
        for h in [
            "x-relight-evaluate-ms",
            "x-relight-rasterize-ms",
            "x-relight-encode-ms",
        ] {
            assert!(r.headers()[h].to_str().unwrap().parse::<f64>().unwrap() >= 0.0);
        }
        assert_eq!(r.headers()["x-relight-size"], "64x48");
        let bytes = r.bytes().await.unwrap();
        let file = s.state.scenes.read().unwrap()["plane"].clone();
        let expected = render_encoded(
            &file,
            &relight_server::render::FrameMode::Wavelet,
            &req.lighting,
            None,
            &req.output,
            &s.state.environments,
            &s.state.limits.frame(),
        )
        .unwrap()
        .bytes;
        assert_eq!(bytes.as_slice(), expected.as_slice(), "{format:?}");
    }
    let png = s
        .post(
            "/v1/scenes/plane/render",
            serde_json::to_vec(&env_request(ImageFormat::Png)).unwrap(),
        )
        .await
        .bytes()
        .await
        .unwrap();
    assert_eq!(image::load_from_memory(&png).unwrap().width(), 64);

    // Explicit coefficients, and a resized preset.
    let req = json!({"lighting": {"kind": "coefficients", "lighting": {"resolution": 8, "terms": [{"index": 128, "rgb": [1.0, 1.0, 1.0]}]}},
                     "view": {"kind": "preset", "name": "top", "width": 32, "height": 16}});
    let r = s.post("/v1/scenes/plane/render", req.to_string()).await;
    assert_eq!(
        (
            r.status().as_u16(),
            r.headers()["x-relight-size"].to_str().unwrap()
        ),
        (200, "32x16")
    );

    let req = json!({"lighting": {"kind": "environment", "name": "city"},
                     "view": {"kind": "camera", "camera": {"origin": [1, 1, 1], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 50, "width": 40, "height": 30}}});
    let r = s.post("/v1/scenes/plane/render", req.to_string()).await;
    assert_eq!(
        (
            r.status().as_u16(),
            r.headers()["x-relight-size"].to_str().unwrap()
        ),
        (200, "40x30")
    );

    // Every kind of bad input gets its own code, and the server keeps serving.
    let coeff = |resolution: u32, terms: Value| {
        json!({"lighting": {"kind": "coefficients", "lighting": {"resolution": resolution, "terms": terms}}}).to_string()
    };
    let cases: Vec<(String, u16, &str)> = vec![
        ("{not json".into(), 400, "invalid_json"),
        (r#"{"lighting": {"kind": "coefficients"}}"#.into(), 400, "invalid_request"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "colour": 1}"#.into(), 400, "invalid_request"),
        (coeff(16, json!([])), 422, "resolution_mismatch"),
        (coeff(12, json!([])), 422, "unsupported_resolution"),
        (coeff(8, json!([{"index": 384, "rgb": [1, 1, 1]}])), 422, "index_out_of_range"),
        (coeff(8, json!([{"index": 3, "rgb": [1, 1, 1]}, {"index": 3, "rgb": [1, 1, 1]}])), 422, "duplicate_index"),
        // JSON has no NaN; a value beyond f32 range arrives as infinity and is refused as non-finite.
        (coeff(8, json!([{"index": 3, "rgb": [1e39, 1, 1]}])), 422, "non_finite_value"),
        (r#"{"lighting": {"kind": "environment", "name": "mars"}}"#.into(), 404, "unknown_environment"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset", "exposure_ev": 1000}}"#.into(), 422, "invalid_environment_parameters"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "view": {"kind": "preset", "name": "side"}}"#.into(), 404, "unknown_camera"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "view": {"kind": "preset", "name": "top", "width": 5000}}"#.into(), 422, "image_too_large"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "view": {"kind": "preset", "name": "top", "width": 200}}"#.into(), 422, "image_too_large"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "view": {"kind": "camera", "camera": {"origin": [0, 0, 1], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 500, "width": 8, "height": 8}}}"#.into(), 422, "invalid_view"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset", "terms": 0}}"#.into(), 422, "too_many_terms"),
        (coeff(8, Value::Array((0..301).map(|i| json!({"index": i, "rgb": [1, 1, 1]})).collect())), 422, "too_many_terms"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "material": {"roughness": 0.2}}"#.into(), 422, "unsupported_for_mode"),
        (r#"{"lighting": {"kind": "environment", "name": "sunset"}, "output": {"format": "jpeg", "quality": 0}}"#.into(), 422, "invalid_output"),
        (format!(r#"{{"pad": "{}"}}"#, "x".repeat(70 * 1024)), 413, "body_too_large"),
    ];
    for (body, status, code) in cases {
        let got = error(s.post("/v1/scenes/plane/render", body.clone()).await).await;
        assert_eq!(
            got,
            (status, code.to_string()),
            "{}",
            &body[..body.len().min(120)]
        );
    }
    assert_eq!(
        error(s.post("/v1/scenes/nope/render", "{}").await).await,
        (404, "unknown_scene".into())
    );

    let metrics = s.get("/metrics").await.text().await.unwrap();
    let value = |name: &str| -> f64 {
        metrics
            .lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap()
            .split(' ')
            .nth(1)
            .unwrap()
            .parse()
            .unwrap()
    };
    assert_eq!(value("relight_frames_total"), 6.0);
    // Which build answers (the state's own: a binary names its commit), and since when.
    let build = format!(
        "relight_build_info{{version=\"{}\",commit=\"unknown\"}} 1",
        env!("CARGO_PKG_VERSION")
    );
    assert!(metrics.lines().any(|l| l == build), "{metrics}");
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let started = value("process_start_time_seconds");
    assert!(
        started <= now + 1.0 && started > now - 86_400.0,
        "{started}"
    );
    assert!(value("relight_request_errors_total") >= 15.0);
    assert_eq!(value("relight_scenes"), 1.0);
    // Timing histograms count every frame, cumulatively up to +Inf.
    assert_eq!(
        value("relight_evaluate_seconds_count"),
        value("relight_frames_total")
    );
    assert_eq!(
        value("relight_encode_seconds_count"),
        value("relight_frames_total")
    );
    assert!(metrics.contains("relight_rasterize_seconds_bucket{le=\"+Inf\"}"));

    // Still serving after all of that.
    assert_eq!(
        s.post(
            "/v1/scenes/plane/render",
            serde_json::to_vec(&env_request(ImageFormat::Png)).unwrap()
        )
        .await
        .status(),
        200
    );
    s.stop().await;
}

#[test]
fn bad_transport_files_are_skipped_at_load() {
    let dir = std::env::temp_dir().join(format!("relight-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = common::plane_transport();
    file.write(&dir.join("good.rlt")).unwrap();
    let bytes = std::fs::read(dir.join("good.rlt")).unwrap();
    std::fs::write(dir.join("cut.rlt"), &bytes[..bytes.len() / 3]).unwrap();
    std::fs::write(dir.join("notes.txt"), "not a scene").unwrap();
    // A damaged mode's file without a wavelet file, and one beside its wavelet file.
    std::fs::write(dir.join("lone.triple.rlt"), b"RLTRIPL").unwrap();
    std::fs::write(dir.join("good.sh.rlt"), b"RLSH").unwrap();
    // A scene baked for the triple and SH modes only, and one of whose two modes' files one is
    // damaged: each is served from the modes' files it has.
    let triple = common::plane_triple_transport();
    triple.write(&dir.join("solo.triple.rlt")).unwrap();
    common::plane_sh_transport()
        .write(&dir.join("solo.sh.rlt"))
        .unwrap();
    triple.write(&dir.join("half.triple.rlt")).unwrap();
    std::fs::write(dir.join("half.sh.rlt"), b"RLSHPRT").unwrap();
    // Scenes of one other mode each: the host is made from each kind of file.
    common::plane_sh_transport()
        .write(&dir.join("shade.sh.rlt"))
        .unwrap();
    let inout = common::plane_inout_transport();
    inout.write(&dir.join("dyed.inout.rlt")).unwrap();
    let state = AppState::new(common::bundled_environments(), Limits::default());
    let failed = state.load_dir(&dir).unwrap();
    assert_eq!(
        state.scenes.read().unwrap().keys().collect::<Vec<_>>(),
        vec!["dyed", "good", "half", "shade", "solo"]
    );
    let scenes = state.scenes.read().unwrap();
    let (solo, half) = (&scenes["solo"], &scenes["half"]);
    assert_eq!(solo.modes(), ["triple", "sh"]);
    assert_eq!(half.modes(), ["triple"]);
    assert_eq!(scenes["good"].modes(), ["wavelet"]);
    assert_eq!(scenes["shade"].modes(), ["sh"]);
    assert_eq!(scenes["dyed"].modes(), ["inout"]);
    let default = |id: &str| scenes[id].frame_mode(None, None, &state.families, None);
    assert!(matches!(default("shade"), Ok(FrameMode::Sh { .. })));
    assert!(matches!(default("dyed"), Ok(FrameMode::InOut { .. })));
    assert_eq!(
        scenes["dyed"].file.meta.receivers as usize,
        inout.positions.len()
    );
    // Without a mode named, its first; the wavelet mode is not baked.
    let mode = |name| solo.frame_mode(name, None, &state.families, None);
    assert!(matches!(mode(None), Ok(FrameMode::Triple { .. })));
    assert!(matches!(
        mode(Some("wavelet")),
        Err(RenderError::ModeNotBaked { .. })
    ));
    assert_eq!(solo.file.meta.cameras, triple.meta.cameras);
    assert_eq!(solo.file.meta.receivers as usize, triple.positions.len());
    let solo_name = solo.file.meta.scene.clone();
    drop(scenes);
    assert_eq!(failed.len(), 4, "{failed:?}");
    assert!(
        failed[0].0.ends_with("cut.rlt") && failed[0].1.contains("truncated"),
        "{failed:?}"
    );
    // The damaged SH sibling leaves its scene without the mode, with its own error.
    assert!(
        failed[1].0.ends_with("good.sh.rlt") && !failed[1].1.contains("wavelet-mode file"),
        "{failed:?}"
    );
    // A replica whose shard does not hold the scene without a wavelet file lists it from its
    // first mode's header, with the modes it was baked for.
    let other = (0..2)
        .map(|index| {
            let shard = scenes::shard::Shard { index, count: 2 };
            let members = vec!["a:8080".to_string(), "b:8080".to_string()];
            relight_server::shard::CatalogueShard::new(shard, members, None).unwrap()
        })
        .find(|c| !c.holds("solo"))
        .unwrap();
    let mut replica = AppState::new(common::bundled_environments(), Limits::default());
    replica.shard = Some(other);
    replica.load_dir(&dir).unwrap();
    assert!(!replica.scenes.read().unwrap().contains_key("solo"));
    let listed = replica.other_shards.read().unwrap()["solo"].clone();
    assert_eq!(listed.modes, ["triple", "sh"]);
    assert_eq!(listed.name, solo_name);
    // The damaged SH file of the scene without a wavelet file, as beside one.
    assert!(failed[2].0.ends_with("half.sh.rlt"), "{failed:?}");
    // The damaged file alone: its reader's error, and no scene.
    assert!(
        failed[3].0.ends_with("lone.triple.rlt") && failed[3].1.contains("truncated"),
        "{failed:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn environments_upload_and_coefficients() {
    let s = start().await;
    let exr = std::fs::read(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/assets/envs/city.exr"),
    )
    .unwrap();
    let r = s
        .send(
            s.client
                .post(format!("{}/v1/environments", s.base))
                .body(exr.clone()),
        )
        .await;
    assert_eq!(r.status(), 200);
    let up: Value = r.json().await.unwrap();
    let id = up["id"].as_str().unwrap().to_string();
    assert_eq!(
        (
            up["width"].as_u64(),
            up["height"].as_u64(),
            up["clamped_texels"].as_u64()
        ),
        (Some(512), Some(256), Some(158))
    );
    let names: Vec<String> = s.get("/v1/environments").await.json().await.unwrap();
    assert!(names.contains(&id) && names.contains(&"sunset".to_string()));

    // The uploaded environment's coefficients, and lighting a scene with it by name.
    let l: protocol::SparseLighting = s
        .get(&format!(
            "/v1/environments/{id}/coefficients?terms=50&weighting=magnitude"
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!((l.resolution, l.terms.len()), (32, 50));
    l.validate().unwrap();
    let l: protocol::SparseLighting = s
        .get(&format!(
            "/v1/environments/{id}/coefficients?terms=20&weighting=transport&scene=plane"
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!((l.resolution, l.terms.len()), (8, 20));
    let req = json!({"lighting": {"kind": "environment", "name": id}});
    assert_eq!(
        s.post("/v1/scenes/plane/render", req.to_string())
            .await
            .status(),
        200
    );

    // Refusals.
    assert_eq!(
        error(
            s.get(&format!(
                "/v1/environments/{id}/coefficients?weighting=transport"
            ))
            .await
        )
        .await,
        (422, "transport_weighting_needs_scene".into())
    );
    assert_eq!(
        error(
            s.get(&format!("/v1/environments/{id}/coefficients?resolution=12"))
                .await
        )
        .await,
        (422, "unsupported_resolution".into())
    );
    assert_eq!(
        error(
            s.get(&format!(
                "/v1/environments/{id}/coefficients?weighting=loud"
            ))
            .await
        )
        .await,
        (400, "invalid_query".into())
    );
    assert_eq!(
        error(s.get("/v1/environments/mars/coefficients").await).await,
        (404, "unknown_environment".into())
    );
    let server = &s;
    let up = |body: Vec<u8>| async move {
        Ok::<_, std::convert::Infallible>(
            server
                .send(
                    server
                        .client
                        .post(format!("{}/v1/environments", server.base))
                        .body(body),
                )
                .await,
        )
    };
    assert_eq!(
        error(up(b"GIF89a".to_vec()).await.unwrap()).await,
        (415, "unsupported_format".into())
    );
    assert_eq!(
        error(up(exr[..exr.len() / 2].to_vec()).await.unwrap()).await,
        (400, "invalid_environment".into())
    );
    // Eight times the limit, far more than loopback socket buffers hold: the client is still
    // sending when the server decides, and must still receive the 413 rather than a reset.
    let mut big = exr.clone();
    big.resize(8 << 20, 0);
    for _ in 0..3 {
        assert_eq!(
            error(up(big.clone()).await.unwrap()).await,
            (413, "upload_too_large".into())
        );
    }
    s.stop().await;
}

/// Sends `request` on a fresh connection and returns everything the server sends until it closes
/// the connection (or resets it), which it must do within ten seconds.
async fn raw_exchange(s: &Server, request: &[u8]) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut tcp = tokio::net::TcpStream::connect(s.base.trim_start_matches("http://"))
        .await
        .unwrap();
    tcp.write_all(request).await.unwrap();
    let mut reply = Vec::new();
    let mut chunk = [0u8; 4096];
    let read_all = async {
        while let Ok(n @ 1..) = tcp.read(&mut chunk).await {
            reply.extend_from_slice(&chunk[..n]);
        }
    };
    tokio::time::timeout(std::time::Duration::from_secs(10), read_all)
        .await
        .expect("the server answers and closes the connection");
    String::from_utf8_lossy(&reply).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_and_stalled_requests_are_answered_and_closed() {
    let s = start().await;
    // A body declared far past the limit is refused at once, before any of it is sent.
    let reply = raw_exchange(
        &s,
        b"POST /v1/environments HTTP/1.1\r\nhost: relight\r\ncontent-length: 1000000000\r\n\r\n",
    )
    .await;
    assert!(reply.starts_with("HTTP/1.1 413"), "{reply}");
    assert!(reply.contains("upload_too_large"), "{reply}");
    // A body that stops arriving is answered 408 once the (here one-second) read timeout passes.
    let reply = raw_exchange(&s, b"POST /v1/scenes/plane/render HTTP/1.1\r\nhost: relight\r\ncontent-type: application/json\r\ncontent-length: 100\r\n\r\n{\"lighting\":").await;
    assert!(reply.starts_with("HTTP/1.1 408"), "{reply}");
    assert!(reply.contains("body_timeout"), "{reply}");
    // A body over the limit that pauses past the read timeout still gets 413: the timeout bounds
    // the bytes within the limit, the discarding of the rest has its own bound.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut tcp = tokio::net::TcpStream::connect(s.base.trim_start_matches("http://"))
            .await
            .unwrap();
        let total = 2 << 20;
        let (first, rest) = (
            vec![0u8; (1 << 20) + 4096],
            vec![0u8; total - (1 << 20) - 4096],
        );
        tcp.write_all(
            format!("POST /v1/environments HTTP/1.1\r\nhost: relight\r\ncontent-length: {total}\r\n\r\n")
                .as_bytes(),
        )
        .await
        .unwrap();
        tcp.write_all(&first).await.unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(1500)).await;
        tcp.write_all(&rest).await.unwrap();
        let mut reply = vec![0u8; 4096];
        let n = tokio::time::timeout(std::time::Duration::from_secs(10), tcp.read(&mut reply))
            .await
            .expect("the server answers")
            .unwrap();
        let reply = String::from_utf8_lossy(&reply[..n]);
        assert!(reply.starts_with("HTTP/1.1 413"), "{reply}");
    }
    // A head that stops arriving: after the same timeout the connection is closed unanswered.
    let reply = raw_exchange(&s, b"GET /healthz HTTP/1.1\r\nhost: rel").await;
    assert!(!reply.contains("200 OK"), "{reply}");
    // The server still serves.
    assert_eq!(s.get("/healthz").await.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batches_render_in_parallel_and_report_each_result() {
    let s = start().await;
    let ok = |rot: f32| json!({"lighting": {"kind": "environment", "name": "sunset", "rotation_deg": rot, "terms": 30}});
    let batch = json!({"requests": [ok(0.0), {"lighting": {"kind": "environment", "name": "mars"}}, ok(90.0)]});
    let r = s
        .post("/v1/scenes/plane/render-batch", batch.to_string())
        .await;
    assert_eq!(
        (
            r.status().as_u16(),
            r.headers()["content-type"].to_str().unwrap()
        ),
        (200, "application/x-ndjson")
    );
    let text = r.text().await.unwrap();
    let mut items: Vec<protocol::api::BatchItem> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    items.sort_by_key(|i| i.index);
    assert_eq!(
        items
            .iter()
            .map(|i| (i.index, i.status))
            .collect::<Vec<_>>(),
        vec![(0, 200), (1, 404), (2, 200)]
    );
    assert_eq!(items[1].error.as_ref().unwrap().code, "unknown_environment");
    // Each image is the one the single-render endpoint gives.
    for (item, rot) in [(&items[0], 0.0), (&items[2], 90.0)] {
        use base64::Engine;
        let img = base64::engine::general_purpose::STANDARD
            .decode(item.image_base64.as_ref().unwrap())
            .unwrap();
        let single = s
            .post("/v1/scenes/plane/render", ok(rot).to_string())
            .await
            .bytes()
            .await
            .unwrap();
        assert_eq!(img, single.to_vec());
        assert_eq!((item.width, item.height), (64, 48));
    }
    assert_eq!(
        error(
            s.post(
                "/v1/scenes/plane/render-batch",
                json!({"requests": []}).to_string()
            )
            .await
        )
        .await,
        (422, "invalid_batch_size".into())
    );
    let many: Vec<Value> = (0..65).map(|_| ok(0.0)).collect();
    assert_eq!(
        error(
            s.post(
                "/v1/scenes/plane/render-batch",
                json!({"requests": many}).to_string()
            )
            .await
        )
        .await,
        (422, "invalid_batch_size".into())
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_document_covers_every_route() {
    let s = start().await;
    let doc: Value = s.get("/v1/openapi.json").await.json().await.unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"));
    // What code generators check first: the document is a valid OpenAPI 3.1 document.
    let errors = common::contract::openapi_schema_errors(&doc);
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    let routes = [
        ("get", "/healthz"),
        ("get", "/readyz"),
        ("get", "/metrics"),
        ("get", "/v1/scenes"),
        ("get", "/v1/scenes/{id}"),
        ("post", "/v1/scenes/{id}/render"),
        ("post", "/v1/scenes/{id}/render-batch"),
        ("get", "/v1/scenes/{id}/stream"),
        ("get", "/v1/environments"),
        ("post", "/v1/environments"),
        ("get", "/v1/environments/{id}/coefficients"),
        ("get", "/v1/environments/{id}/image"),
        ("get", "/v1/scenes/{id}/transport-weights"),
        ("post", "/v1/admin/scenes"),
        ("delete", "/v1/admin/scenes/{id}"),
        ("get", "/v1/openapi.json"),
    ];
    for (method, path) in routes {
        assert!(
            doc["paths"][path][method].is_object(),
            "{method} {path} is not documented"
        );
    }
    assert_eq!(
        doc["paths"].as_object().unwrap().len(),
        15,
        "documented paths: {:?}",
        doc["paths"].as_object().unwrap().keys().collect::<Vec<_>>()
    );
    for schema in [
        "RenderRequest",
        "LightingSpec",
        "ViewSpec",
        "OutputSpec",
        "SceneInfo",
        "ErrorBody",
        "SparseLighting",
        "Camera",
    ] {
        assert!(
            doc["components"]["schemas"][schema].is_object(),
            "schema {schema} missing"
        );
    }
    // The render request's lighting is the tagged union the handler parses.
    let spec = serde_json::to_string(&doc["components"]["schemas"]["LightingSpec"]).unwrap();
    assert!(
        spec.contains("coefficients") && spec.contains("environment"),
        "{spec}"
    );
    s.stop().await;
}

/// The triple mode over HTTP: listed with its families; with the baked Lambertian material it
/// renders the wavelet mode's frame; a swapped glossy member changes the frame; every bad mode or
/// material has its own code.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn triple_mode_renders_swaps_materials_and_names_every_error() {
    let s = start_with(common::triple_state(limits())).await;
    let info: SceneInfo = s.get("/v1/scenes/plane").await.json().await.unwrap();
    assert_eq!(info.modes, ["wavelet", "triple", "sh", "inout"]);
    assert_eq!(info.material_families["ggx"].parameter, "alpha");
    assert!(info.material_families["ggx"].grid.contains(&0.2));
    let flat: SceneInfo = s.get("/v1/scenes/flat").await.json().await.unwrap();
    assert_eq!(flat.modes, ["wavelet"]);
    assert!(flat.material_families.is_empty());

    let s = &s;
    let render =
        |body: Value| async move { s.post("/v1/scenes/plane/render", body.to_string()).await };
    let dir = std::env::temp_dir().join(format!("relight-http-triple-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dir = &dir;
    let exr = |r: Reply| async move { r.exr_rgb() };
    let lighting = json!({"kind": "environment", "name": "sunset", "terms": 300});
    let output = json!({"format": "exr", "background": "black"});
    let wavelet = exr(render(json!({"lighting": lighting, "output": output})).await).await;
    let triple =
        exr(render(json!({"lighting": lighting, "output": output, "mode": "triple"})).await).await;
    // Same vertices, rays and lighting; the triple mode's visibility is 16-bit per row.
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (a, b) in triple.iter().zip(&wavelet) {
        num += (*a as f64 - *b as f64).powi(2);
        den += (*b as f64).powi(2);
    }
    assert!(
        den > 0.0 && (num / den).sqrt() < 1e-3,
        "relative L2 {}",
        (num / den).sqrt()
    );

    // A glossy member swapped in: the frame is the shared pipeline's, byte for byte, and far from
    // the Lambertian one.
    let material = json!({"m": {"type": "rough_conductor", "alpha": 0.1, "specular_reflectance": [0.9, 0.6, 0.5]}});
    let r = render(
        json!({"lighting": lighting, "output": output, "mode": "triple", "material": material}),
    )
    .await;
    assert_eq!(r.status(), 200);
    let bytes = r.bytes().await.unwrap();
    let scene = s.state.scenes.read().unwrap()["plane"].clone();
    let mode = scene
        .frame_mode(Some("triple"), Some(&material), &s.state.families, None)
        .unwrap();
    let expected = render_encoded(
        &scene,
        &mode,
        &serde_json::from_value(lighting.clone()).unwrap(),
        None,
        &serde_json::from_value(output.clone()).unwrap(),
        &s.state.environments,
        &s.state.limits.frame(),
    )
    .unwrap();
    assert_eq!(bytes.as_slice(), expected.bytes.as_slice());
    let path = dir.join("glossy.exr");
    std::fs::write(&path, &bytes).unwrap();
    let glossy: Vec<f32> = relight_server::encode::read_exr(&path)
        .unwrap()
        .rgb
        .into_iter()
        .flatten()
        .collect();
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (a, b) in glossy.iter().zip(&triple) {
        num += (*a as f64 - *b as f64).powi(2);
        den += (*b as f64).powi(2);
    }
    assert!(
        (num / den).sqrt() > 0.1,
        "glossy vs Lambertian: relative L2 {}",
        (num / den).sqrt()
    );

    let cases = [
        (
            json!({"mode": "wavelet", "material": {"m": {"type": "lambertian", "albedo": [1, 1, 1]}}}),
            422,
            "unsupported_for_mode",
        ),
        (json!({"mode": "photon_mapping"}), 422, "unknown_mode"),
        (
            json!({"mode": "triple", "material": {"nope": {"type": "rough_conductor", "alpha": 0.2}}}),
            404,
            "unknown_material",
        ),
        (
            json!({"mode": "triple", "material": {"m": {"type": "rough_conductor"}}}),
            422,
            "invalid_material",
        ),
        (
            json!({"mode": "triple", "material": {"m": {"type": "rough_conductor", "alpha": 2.0}}}),
            422,
            "invalid_material",
        ),
        (
            json!({"mode": "triple", "material": ["m"]}),
            422,
            "invalid_material",
        ),
        (
            json!({"mode": "triple", "material": {"m": {"type": "rough_conductor", "alpha": 0.22}}}),
            422,
            "material_parameter_out_of_range",
        ),
        (
            json!({"mode": "triple", "material": {"m": {"type": "rough_plastic", "alpha": 0.2, "int_ior": 1.3}}}),
            422,
            "material_not_in_family",
        ),
    ];
    for (extra, status, code) in cases {
        let mut body = json!({"lighting": lighting});
        body.as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        assert_eq!(
            error(render(body.clone()).await).await,
            (status, code.to_string()),
            "{body}"
        );
    }
    let r = s
        .post(
            "/v1/scenes/flat/render",
            json!({"lighting": lighting, "mode": "triple"}).to_string(),
        )
        .await;
    assert_eq!(error(r).await, (422, "mode_not_baked".to_string()));
    std::fs::remove_dir_all(dir).unwrap();
}

/// The in–out mode over HTTP: listed; with the baked Lambertian material (one factor) it renders
/// the wavelet mode's frame; a recoloured material is projected onto the baked factors exactly; a
/// glossy one they cannot hold is refused with its code.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inout_mode_renders_projects_materials_and_names_its_errors() {
    let s = start_with(common::triple_state(limits())).await;
    let s = &s;
    let render =
        |body: Value| async move { s.post("/v1/scenes/plane/render", body.to_string()).await };
    let lighting = json!({"kind": "environment", "name": "sunset", "terms": 300});
    let output = json!({"format": "exr", "background": "black"});
    let wavelet = render(json!({"lighting": lighting, "output": output}))
        .await
        .exr_rgb();
    let inout = render(json!({"lighting": lighting, "output": output, "mode": "inout"}))
        .await
        .exr_rgb();
    // The same rays; the wavelet file is 16-bit, the in–out file's one factor too.
    let e = relative_l2(&inout, &wavelet);
    assert!(e < 2e-3, "relative L2 {e}");
    // Half the albedo in every channel: the same factor, half the light.
    let half = json!({"m": {"type": "lambertian", "albedo": [0.3, 0.25, 0.2]}});
    let dimmed =
        render(json!({"lighting": lighting, "output": output, "mode": "inout", "material": half}))
            .await
            .exr_rgb();
    let halved: Vec<f32> = inout.iter().map(|x| x * 0.5).collect();
    let e = relative_l2(&dimmed, &halved);
    assert!(e < 1e-5, "relative L2 {e}");
    for (extra, status, code) in [
        (
            json!({"material": {"m": {"type": "phong", "exponent": 50}}}),
            422,
            "material_not_representable",
        ),
        (
            json!({"material": {"nope": {"type": "lambertian", "albedo": [1, 1, 1]}}}),
            404,
            "unknown_material",
        ),
        (
            json!({"material": {"m": {"type": "lambertian", "albedo": [2, 1, 1]}}}),
            422,
            "invalid_material",
        ),
    ] {
        let mut body = json!({"lighting": lighting, "mode": "inout"});
        body.as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        assert_eq!(
            error(render(body.clone()).await).await,
            (status, code.to_string()),
            "{body}"
        );
    }
    let r = s
        .post(
            "/v1/scenes/flat/render",
            json!({"lighting": lighting, "mode": "inout"}).to_string(),
        )
        .await;
    assert_eq!(error(r).await, (422, "mode_not_baked".to_string()));
}

/// Relative L2 distance of two frames' linear values.
fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        num += (*x as f64 - *y as f64).powi(2);
        den += (*y as f64).powi(2);
    }
    assert!(den > 0.0, "an all-black frame");
    (num / den).sqrt()
}

/// The SH mode over HTTP: listed; band-limited SH lighting gives the wavelet mode's frame of its
/// reconstruction; a named environment turns by the SH rotation the way the environment turns;
/// every bad SH request has its own code.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sh_mode_agrees_with_the_wavelet_mode_and_names_every_error() {
    // Every Haar term of the 6×8² basis: the wavelet mode's side of the comparisons.
    let s = start_with(common::triple_state(Limits {
        max_terms: 384,
        ..limits()
    }))
    .await;
    let s = &s;
    let render =
        |body: Value| async move { s.post("/v1/scenes/plane/render", body.to_string()).await };
    let exr = |r: Reply| async move { r.exr_rgb() };
    let output = json!({"format": "exr", "background": "black"});

    // Order-2 lighting: a sky brighter towards +Y and +X. The SH mode (order 6 transfer) and the
    // wavelet mode (every Haar term of its reconstruction at the 6×8² texel centres) integrate the
    // same rows; they differ only by texel means against texel centres.
    let mut coefficients = vec![[0.0f32; 3]; 9];
    coefficients[0] = [3.0, 3.0, 3.2];
    coefficients[2] = [1.0, 0.9, 0.8]; // Y₁₀ ∝ z
    coefficients[3] = [0.6, 0.5, 0.2]; // Y₁₁ ∝ x
    coefficients[6] = [0.3, 0.3, 0.3]; // Y₂₀
    let sh_light = json!({"kind": "sh", "lighting": {"order": 2, "coefficients": coefficients}});
    let wavelet = exr(render(json!({"lighting": sh_light, "output": output})).await).await;
    let sh = exr(render(json!({"lighting": sh_light, "output": output, "mode": "sh"})).await).await;
    let d = relative_l2(&sh, &wavelet);
    assert!(
        d < 0.01,
        "SH against wavelet, band-limited light: relative L2 {d}"
    );

    // A named environment turned by 90°: the SH rotation of the unturned map's projection against
    // the SH projection of the turned map's Haar coefficients (sent as coefficients, every term).
    // A quarter turn about +Y maps the cube's texels onto texels, so the two agree to rounding;
    // the opposite turn is far off.
    let env = |rot: f32| json!({"kind": "environment", "name": "studio", "rotation_deg": rot, "terms": 0});
    let scene = s.state.scenes.read().unwrap()["plane"].clone();
    let haar90 = relight_server::render::resolve_lighting(
        &scene.file,
        &serde_json::from_value(env(90.0)).unwrap(),
        &s.state.environments,
    )
    .unwrap();
    let coefficients = json!({"kind": "coefficients", "lighting": haar90});
    let projected =
        exr(render(json!({"lighting": coefficients, "output": output, "mode": "sh"})).await).await;
    let sh90 =
        exr(render(json!({"lighting": env(90.0), "output": output, "mode": "sh"})).await).await;
    let sh270 =
        exr(render(json!({"lighting": env(-90.0), "output": output, "mode": "sh"})).await).await;
    let (turned, opposite) = (
        relative_l2(&sh90, &projected),
        relative_l2(&sh270, &projected),
    );
    assert!(
        turned < 1e-4 && opposite > 0.1,
        "SH rotation by 90° against the projection of the turned map: {turned}; by −90°: {opposite}"
    );

    // Glossy transfer: a Phong material swapped in shows; the baked Lambertian one, named
    // explicitly, takes the glossy path at its order and stays near the diffuse transfer's frame
    // (order 3 against 6). That highlights follow the view is held in server::sh's tests.
    let sunset = json!({"kind": "environment", "name": "sunset", "terms": 0});
    let view = |x: f32| json!({"kind": "camera", "camera": {"origin": [x, 1.5, 1.5], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 50, "width": 64, "height": 48}});
    let view = &view;
    let phong = json!({"m": {"type": "phong", "exponent": 8, "specular_reflectance": [0.7, 0.7, 0.7], "diffuse_reflectance": [0.2, 0.2, 0.2]}});
    let baked = json!({"m": {"type": "lambertian", "albedo": [0.6, 0.5, 0.4]}});
    let frame = |material: &Value, x: f32| {
        let body = json!({"lighting": sunset, "output": output, "mode": "sh", "material": material, "view": view(x)});
        async move { exr(render(body).await).await }
    };
    let diffuse = exr(render(
        json!({"lighting": sunset, "output": output, "mode": "sh", "view": view(0.0)}),
    )
    .await)
    .await;
    let lambertian = frame(&baked, 0.0).await;

    // SH coefficients with the environment they came from as their backdrop (what the browser's SH
    // panel sends): the scene is lit by the coefficients, and the `environment` background shows
    // the map itself, as for Haar coefficients, where the frame without it shows the coefficients'
    // reconstruction.
    let backed =
        json!({"kind": "sh", "lighting": sh_light["lighting"], "backdrop": {"name": "sunset"}});
    let with_map = json!({"format": "exr", "background": "environment", "antialias": false});
    let shown = |lighting: &Value, mode: &str| {
        let body =
            json!({"lighting": lighting, "output": with_map, "mode": mode, "view": view(0.0)});
        async move { exr(render(body).await).await }
    };
    let (backdrop, rebuilt, map) = (
        shown(&backed, "sh").await,
        shown(&sh_light, "sh").await,
        shown(&sunset, "wavelet").await,
    );
    let (mut behind, mut lit) = (0, 0);
    for ((b, r), m) in backdrop.chunks(3).zip(rebuilt.chunks(3)).zip(map.chunks(3)) {
        if b == r {
            lit += 1;
        } else {
            assert_eq!(b, m, "a background pixel is the map's");
            behind += 1;
        }
    }
    assert!(
        behind > 100 && lit > 100,
        "{behind} background and {lit} lit pixels"
    );
    let unknown = json!({"lighting": {"kind": "sh", "lighting": sh_light["lighting"], "backdrop": {"name": "nowhere"}}, "mode": "sh"});
    assert_eq!(
        error(render(unknown).await).await,
        (404, "unknown_environment".to_string())
    );
    let info: SceneInfo = s.get("/v1/scenes/plane").await.json().await.unwrap();
    assert_eq!(info.sh_order, Some(6));
    let flat: SceneInfo = s.get("/v1/scenes/flat").await.json().await.unwrap();
    assert_eq!(flat.sh_order, None);

    let d = relative_l2(&lambertian, &diffuse);
    assert!(
        d < 0.05,
        "Lambertian through the glossy path against the diffuse transfer: {d}"
    );
    let glossy = frame(&phong, 0.0).await;
    assert!(
        relative_l2(&glossy, &lambertian) > 0.05,
        "the Phong material shows"
    );

    let ok_light = json!({"kind": "environment", "name": "sunset"});
    let cases = [
        (
            json!({"lighting": ok_light, "mode": "sh", "material": {"nope": {"type": "lambertian", "albedo": [1, 1, 1]}}}),
            404,
            "unknown_material",
        ),
        (
            json!({"lighting": ok_light, "mode": "sh", "material": {"m": {"type": "phong"}}}),
            422,
            "invalid_material",
        ),
        (
            json!({"lighting": {"kind": "sh", "lighting": {"order": 2, "coefficients": [[1, 1, 1]]}}, "mode": "sh"}),
            422,
            "sh_length_mismatch",
        ),
        (
            json!({"lighting": {"kind": "sh", "lighting": {"order": 31, "coefficients": []}}}),
            422,
            "unsupported_sh_order",
        ),
    ];
    for (body, status, code) in cases {
        assert_eq!(
            error(render(body.clone()).await).await,
            (status, code.to_string()),
            "{body}"
        );
    }
    let r = s
        .post(
            "/v1/scenes/flat/render",
            json!({"lighting": ok_light, "mode": "sh"}).to_string(),
        )
        .await;
    assert_eq!(error(r).await, (422, "mode_not_baked".to_string()));
}

/// `GET /v1/environments/{id}/image`: the server's own image, bit for bit, when it fits
/// `max_width`; halved by 2×2 means until it does; its own error codes.
#[tokio::test]
async fn environment_images_come_back_exact_or_halved() {
    let s = start().await;
    let library = &s.state.environments;
    let full = library.get("sunset").unwrap();
    let read = |r: Reply| async move {
        assert_eq!(r.status(), 200);
        assert_eq!(r.headers()["content-type"], "application/octet-stream");
        let size = |h: &str| r.headers()[h].to_str().unwrap().parse::<u32>().unwrap();
        let (w, h) = (size("x-relight-width"), size("x-relight-height"));
        let bytes = r.bytes().await.unwrap();
        let texels: Vec<[f32; 3]> = bytes
            .chunks_exact(12)
            .map(|c| {
                std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
            })
            .collect();
        protocol::LatLongImage {
            width: w,
            height: h,
            texels,
        }
    };
    let exact = read(
        s.get(&format!(
            "/v1/environments/sunset/image?max_width={}",
            full.width
        ))
        .await,
    )
    .await;
    assert_eq!(exact, *full);
    let quarter = read(
        s.get(&format!(
            "/v1/environments/sunset/image?max_width={}",
            full.width / 4 + 1
        ))
        .await,
    )
    .await;
    assert_eq!(quarter, full.halved().unwrap().halved().unwrap());
    assert_eq!(
        (quarter.width, quarter.height),
        (full.width / 4, full.height / 4)
    );
    // One texel of a halving by hand: the mean of its 2×2 block.
    let half = full.halved().unwrap();
    let (x, y, w) = (5usize, 3usize, full.width as usize);
    let block =
        [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(dx, dy)| full.texels[(2 * y + dy) * w + 2 * x + dx]);
    for c in 0..3 {
        let mean = 0.25 * (block[0][c] + block[1][c] + block[2][c] + block[3][c]);
        assert_eq!(half.texels[y * half.width as usize + x][c], mean);
    }
    assert_eq!(
        error(s.get("/v1/environments/nowhere/image").await).await,
        (404, "unknown_environment".into())
    );
    assert_eq!(
        error(s.get("/v1/environments/sunset/image?max_width=wide").await).await,
        (400, "invalid_query".into())
    );
    s.stop().await;
}

/// A request for the browser client's files, which the API document does not describe.
async fn web(s: &Server, path: &str) -> reqwest::Response {
    s.client
        .get(format!("{}{path}", s.base))
        .send()
        .await
        .unwrap()
}

/// The browser client at `/`: its index revalidated on every load, its content-hashed assets cached
/// for a year, with their types; without a build, `/` says how to make one; the API is unchanged.
#[tokio::test]
async fn the_browser_client_is_served_with_types_and_caching() {
    let dist = std::env::temp_dir().join(format!("relight-web-{}", std::process::id()));
    std::fs::create_dir_all(dist.join("assets")).unwrap();
    std::fs::write(
        dist.join("index.html"),
        "<!doctype html><title>Relight</title>",
    )
    .unwrap();
    std::fs::write(dist.join("assets/index-abc123.js"), "console.log(1)").unwrap();
    std::fs::write(dist.join("assets/index-abc123.css"), "body{}").unwrap();
    let mut state = common::plane_state(limits());
    state.web_dir = Some(dist.clone());
    let s = start_with(state).await;
    let r = web(&s, "/").await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "text/html; charset=utf-8");
    assert_eq!(r.headers()["cache-control"], "no-cache");
    assert!(r.text().await.unwrap().contains("<title>Relight</title>"));
    for (path, kind) in [
        ("index-abc123.js", "text/javascript"),
        ("index-abc123.css", "text/css"),
    ] {
        let r = web(&s, &format!("/assets/{path}")).await;
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(r.headers()["content-type"], kind);
        assert_eq!(
            r.headers()["cache-control"],
            "public, max-age=31536000, immutable"
        );
    }
    assert_eq!(web(&s, "/assets/missing.js").await.status(), 404);
    assert_eq!(s.get("/assets/../index.html").await.status(), 404);
    assert_eq!(s.get("/v1/scenes").await.status(), 200);
    assert_eq!(
        error(s.get("/v1/nothing").await).await,
        (404, "not_found".into())
    );
    s.stop().await;
    std::fs::remove_dir_all(&dist).unwrap();
    // A build directory without its index.
    let mut state = common::plane_state(limits());
    state.web_dir = Some(std::env::temp_dir().join("relight-web-missing"));
    let s = start_with(state).await;
    assert_eq!(
        error(s.get("/").await).await,
        (404, "web_client_not_built".into())
    );
    s.stop().await;
}

/// `GET /v1/scenes/{id}/transport-weights`: the weights the server's transport weighting uses,
/// every f32 exact, so that a client's own approximation keeps the same terms.
#[tokio::test]
async fn transport_weights_are_the_servers_exactly() {
    let s = start().await;
    let r = s.get("/v1/scenes/plane/transport-weights").await;
    assert_eq!(r.status(), 200);
    let body: Value = r.json().await.unwrap();
    let scene = s.state.scenes.read().unwrap()["plane"].clone();
    assert_eq!(body["resolution"], scene.file.meta.resolution);
    let weights: Vec<f32> = body["weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(weights, *scene.file.column_weights());
    assert_eq!(
        error(s.get("/v1/scenes/nowhere/transport-weights").await).await,
        (404, "unknown_scene".into())
    );
    s.stop().await;
}

/// `serve` warms the triple mode's BRDF families on a background thread; `/metrics` counts the
/// families still warming, down to zero (what a benchmark or a readiness check waits for).
#[tokio::test]
async fn family_warm_up_is_counted_in_the_metrics() {
    let s = start_with(common::triple_state(limits())).await;
    assert_eq!(families_warming(&s).await, 0);
    s.state.warm_families();
    warm_up_counted_then_done(&s).await;
    s.stop().await;
}

/// A server whose only glossy scene is in the SH mode (glossy matrices, no triple bake) builds no
/// family tables but warms the members' parameterizations, counted the same way; with neither, it
/// warms nothing.
#[tokio::test]
async fn glossy_sh_scenes_warm_the_family_members_alone() {
    // The plane served with the wavelet mode and `sh` alone.
    let serve_with = |sh: scenes::sh::ShTransportFile| {
        let state = AppState::new(common::bundled_environments(), limits());
        let modes = relight_server::render::ModeFiles {
            sh: Some(sh),
            ..Default::default()
        };
        state
            .insert_scene("plane", common::plane_transport(), modes)
            .unwrap();
        start_with(state)
    };
    let s = serve_with(common::plane_sh_transport()).await;
    s.state.warm_families();
    warm_up_counted_then_done(&s).await;
    use scenes::brdf::family::{FamilyKind, FamilySpec};
    let members: usize = FamilyKind::ALL
        .into_iter()
        .map(|k| FamilySpec::default_for(k).grid.len())
        .sum();
    assert_eq!(s.state.families.integrations(), members);
    s.stop().await;

    // Diffuse SH matrices alone: nothing to warm (a warm-up would be counted at once).
    let s = serve_with(common::plane_sh_diffuse()).await;
    s.state.warm_families();
    assert_eq!(families_warming(&s).await, 0);
    s.stop().await;
}

/// After `warm_families`: the three families of one basis are counted before its thread starts
/// (their work takes far longer than a request), and the count falls to zero within 300 s.
async fn warm_up_counted_then_done(s: &Server) {
    let started = families_warming(s).await;
    assert!((1..=3).contains(&started), "{started}");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while families_warming(s).await > 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "families still warming"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}

/// `/metrics`' count of BRDF families still warming.
async fn families_warming(s: &Server) -> i64 {
    let text = s.get("/metrics").await.text().await.unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix("relight_brdf_families_warming "))
        .unwrap()
        .parse()
        .unwrap()
}

/// A scene served while its other modes bake (the demo's first run): its info lists the modes
/// pending, and reloading it from its directory once a mode's sibling file is written adds the
/// mode for new sessions and requests, while a session opened before keeps the scene it opened.
#[tokio::test]
async fn modes_baked_while_serving_join_the_scene() {
    let dir = std::env::temp_dir().join(format!("relight-pending-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let wavelet = dir.join("plane.rlt");
    common::plane_transport().write(&wavelet).unwrap();
    let state = AppState::new(common::bundled_environments(), limits());
    assert!(state.load_dir(&dir).unwrap().is_empty());
    state
        .pending_modes
        .write()
        .unwrap()
        .insert("plane".into(), vec!["inout".into()]);
    let s = start_with(state).await;
    let info: Value = s.get("/v1/scenes/plane").await.json().await.unwrap();
    assert_eq!(info["modes"], serde_json::json!(["wavelet"]));
    assert_eq!(info["pending_modes"], serde_json::json!(["inout"]));
    let before = s.state.scenes.read().unwrap()["plane"].clone();
    let request = serde_json::json!({
        "mode": "inout",
        "lighting": {"kind": "environment", "name": "sunset", "terms": 100},
    });
    let r = s.post("/v1/scenes/plane/render", request.to_string()).await;
    assert_eq!(error(r).await, (422, "mode_not_baked".into()));
    // The bake lands: its file beside the wavelet one, the scene reloaded, the mode no longer
    // pending.
    common::plane_inout_transport()
        .write(&relight_server::modes::sibling(
            &wavelet,
            relight_server::render::INOUT,
        ))
        .unwrap();
    assert!(s.state.load_scene("plane", &wavelet).is_empty());
    s.state.pending_modes.write().unwrap().remove("plane");
    let info: Value = s.get("/v1/scenes/plane").await.json().await.unwrap();
    assert_eq!(info["modes"], serde_json::json!(["wavelet", "inout"]));
    assert_eq!(info["pending_modes"], serde_json::json!([]));
    let r = s.post("/v1/scenes/plane/render", request.to_string()).await;
    assert_eq!(r.status(), 200);
    assert!(
        before.inout.is_none(),
        "the scene opened before is unchanged"
    );
    s.stop().await;
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `serve` projects each scene's default environment at start (`AppState::warm_environments`):
/// the projection a first session's lighting asks for is then cached. A scene naming an
/// environment the library does not have is passed over.
#[test]
fn served_scenes_default_environments_are_projected_at_start() {
    let state = AppState::new(common::bundled_environments(), Limits::default());
    let mut lit = common::plane_transport();
    lit.meta.default_environment = Some("sunset".into());
    let layout = protocol::CubemapLayout::new(lit.meta.resolution).unwrap();
    state.insert_scene("lit", lit, Default::default()).unwrap();
    let mut unknown = common::plane_transport();
    unknown.meta.environments = vec!["nowhere".into()];
    state
        .insert_scene("unknown", unknown, Default::default())
        .unwrap();
    // A scene with the SH mode has its default environment projected onto its SH basis too.
    let mut sh = common::plane_transport();
    sh.meta.default_environment = Some("studio".into());
    let sh = state
        .insert_scene(
            "sh",
            sh,
            relight_server::render::ModeFiles {
                sh: Some(common::plane_sh_transport()),
                ..Default::default()
            },
        )
        .unwrap();
    let sh = sh.sh.as_ref().unwrap();
    assert!(!state.environments.is_projected("sunset", layout, 0.0));
    assert!(!sh.has_projected("studio"));
    state.warm_environments();
    assert!(state.environments.is_projected("sunset", layout, 0.0));
    assert!(state.environments.is_projected("studio", layout, 0.0));
    assert!(sh.has_projected("studio"));
    assert!(!sh.has_projected("sunset"));
    assert!(!state.environments.is_projected("sunset", layout, 10.0));
    assert!(!state.environments.is_projected("nowhere", layout, 0.0));
}

/// Renders of one view share its visibility: the first is rasterized and remembered, the second
/// rasterized and kept, later ones (any lighting) only shaded, and every frame is byte for byte
/// the frame a server that never saw the view renders.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn renders_of_one_view_share_its_visibility_and_the_same_frames() {
    let s = start().await;
    let metric = |name: &'static str| {
        let s = &s;
        async move {
            let text = s.get("/metrics").await.text().await.unwrap();
            text.lines()
                .find_map(|l| l.strip_prefix(name)?.strip_prefix(' '))
                .unwrap_or_else(|| panic!("{name} missing"))
                .parse::<u64>()
                .unwrap()
        }
    };
    async fn render(s: &Server, req: &RenderRequest) -> Vec<u8> {
        let r = s
            .post("/v1/scenes/plane/render", serde_json::to_vec(req).unwrap())
            .await;
        assert_eq!(r.status(), 200);
        r.bytes().await.unwrap().to_vec()
    }
    let a = env_request(ImageFormat::Exr);
    let mut b = a.clone();
    b.lighting = LightingSpec::Environment {
        name: "sunset".into(),
        rotation_deg: 120.0,
        exposure_ev: 0.5,
        terms: 60,
        weighting: Weighting::Area,
    };
    let first = render(&s, &a).await;
    assert_eq!(
        (
            metric("relight_shared_view_bytes").await,
            metric("relight_shared_view_hits_total").await
        ),
        (0, 0),
        "a view seen once is not kept"
    );
    assert_eq!(render(&s, &a).await, first);
    assert!(metric("relight_shared_view_bytes").await > 0);
    let shaded = render(&s, &b).await;
    assert_eq!(metric("relight_shared_view_hits_total").await, 1);
    assert_eq!(render(&s, &a).await, first);
    assert_eq!(metric("relight_shared_view_hits_total").await, 2);
    // A server that never saw the view rasterizes the same frame.
    let fresh = start().await;
    assert_eq!(render(&fresh, &b).await, shaded);
    fresh.stop().await;
    s.stop().await;
}
