//! Scale-out end to end: two `relight serve --shard` replicas on loopback behind nginx, routed by
//! the same routing files as the cluster's router (deploy/k8s/base/router), show that every scene's requests
//! and WebSocket sessions reach the replica that holds it, and that nginx's consistent hash agrees
//! with the servers' own shard function (`relight_server::shard`) on many more ids than there are
//! scenes. Needs Debian's `nginx-light` (scripts/install-system-packages.sh installs it).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use protocol::stream::FrameHeader;
use relight_server::shard::{members, CatalogueShard};
use scenes::shard::Shard;
use tokio_tungstenite::tungstenite::Message;

mod common;

/// Kills the child when dropped (a failed assertion must not leave servers running).
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// nginx, stopped when dropped with `nginx -s stop` (its master then stops its workers; killing
/// the master would leave them running).
struct Nginx {
    master: Child,
    prefix: PathBuf,
}

impl Nginx {
    /// Sends the running nginx `signal` (`stop`, `reload`) as `nginx -s` does; whether it went.
    fn signal(&self, signal: &str) -> bool {
        let prefix = self.prefix.to_str().unwrap();
        Command::new(nginx())
            .args(["-p", prefix, "-c", "nginx.conf", "-s", signal])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    }
}

impl Drop for Nginx {
    fn drop(&mut self) {
        if !self.signal("stop") {
            let _ = self.master.kill();
        }
        let _ = self.master.wait();
    }
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn nginx() -> PathBuf {
    ["/usr/sbin/nginx", "/usr/bin/nginx"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .expect(
            "nginx is not installed: run scripts/install-system-packages.sh (Debian's nginx-light)",
        )
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits until `url` answers 200.
async fn wait_ready(client: &reqwest::Client, url: &str) {
    let start = Instant::now();
    loop {
        if let Ok(r) = client.get(url).send().await {
            if r.status() == 200 {
                return;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{url} never became ready"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn nginx_conf(dir: &Path, listen: u16, servers: &[String]) -> String {
    let router = repo().join("deploy/k8s/base/router");
    let r = |f: &str| router.join(f).display().to_string();
    let d = dir.display();
    let upstream: String = servers
        .iter()
        .map(|s| format!("        server {s} max_fails=0;\n"))
        .collect();
    format!(
        r#"worker_processes 1;
pid {d}/nginx.pid;
error_log {d}/error.log warn;
events {{ worker_connections 256; }}
http {{
    access_log {d}/access.log;
    client_body_temp_path {d}/body;
    proxy_temp_path {d}/proxy;
    fastcgi_temp_path {d}/fastcgi;
    uwsgi_temp_path {d}/uwsgi;
    scgi_temp_path {d}/scgi;
    include {scene_key};
    upstream relight {{
        include {upstream_hash};
{upstream}    }}
    server {{
        listen 127.0.0.1:{listen};
        include {locations};
    }}
}}
"#,
        scene_key = r("scene-key.conf"),
        upstream_hash = r("upstream-hash.conf"),
        locations = r("locations.conf"),
    )
}

/// `relight serve` of `scenes` as replica `i` of `servers` (each its shard, `--shard i/COUNT`,
/// with `extra` arguments).
fn start_replicas(scenes: &Path, servers: &[String], extra: &[&str]) -> Vec<Running> {
    let spec = servers.join(",");
    (0..servers.len())
        .map(|i| {
            let shard = format!("{i}/{}", servers.len());
            let mut args = vec![
                "serve",
                "--scenes",
                scenes.to_str().unwrap(),
                "--addr",
                &servers[i],
                "--backend",
                "cpu",
                "--shard",
                &shard,
                "--shard-members",
                &spec,
            ];
            args.extend_from_slice(extra);
            Running(
                Command::new(env!("CARGO_BIN_EXE_relight"))
                    .args(&args)
                    .env("RUST_LOG", "error")
                    .stdout(Stdio::null())
                    .spawn()
                    .expect("start relight serve"),
            )
        })
        .collect()
}

/// nginx on `listen` in `dir`, routing to `upstream` with the deployment's routing files.
fn start_nginx(dir: &Path, listen: u16, upstream: &[String]) -> Nginx {
    std::fs::write(dir.join("nginx.conf"), nginx_conf(dir, listen, upstream)).unwrap();
    Nginx {
        master: Command::new(nginx())
            .args([
                "-p",
                dir.to_str().unwrap(),
                "-c",
                "nginx.conf",
                "-g",
                "daemon off;",
            ])
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start nginx"),
        prefix: dir.to_path_buf(),
    }
}

impl Nginx {
    /// Rewrites the configuration with `upstream` and reloads it, as an operator (or a DNS
    /// update with `resolve`) changes the members; returns once the new workers route.
    async fn reload(&self, listen: u16, upstream: &[String]) {
        std::fs::write(
            self.prefix.join("nginx.conf"),
            nginx_conf(&self.prefix, listen, upstream),
        )
        .unwrap();
        assert!(self.signal("reload"), "nginx -s reload");
        // The old workers finish and exit; give the new ones a moment to take the socket.
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// The JSON body of `GET url`.
async fn get_json(client: &reqwest::Client, url: &str) -> serde_json::Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

/// Through the router: each id's status and the shard that answered.
async fn route(client: &reqwest::Client, front: &str, ids: &[String]) -> Vec<(u16, String)> {
    let mut out = Vec::new();
    for id in ids {
        let r = client
            .get(format!("{front}/v1/scenes/{id}"))
            .send()
            .await
            .unwrap();
        let shard = r.headers()["x-relight-shard"].to_str().unwrap().to_string();
        out.push((r.status().as_u16(), shard));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nginx_routes_every_scene_to_the_replica_whose_shard_holds_it() {
    nginx();
    let dir = std::env::temp_dir().join(format!("relight-router-{}", std::process::id()));
    let scenes_dir = dir.join("scenes");
    std::fs::create_dir_all(&scenes_dir).unwrap();
    // One small bake under six scene ids (a scene's id is its file's stem).
    let plane = common::plane_transport();
    let ids: Vec<String> = ["lobby", "atrium", "stage", "garden", "kitchen", "studio"]
        .map(String::from)
        .to_vec();
    for id in &ids {
        plane.write(&scenes_dir.join(format!("{id}.rlt"))).unwrap();
    }
    // The ring hashes the members' names, ports included, and the ports are the system's
    // choice: about one draw in 30 gives one member all six ids. Such a draw tests nothing
    // about routing, so draw again (bounded) until both shards hold a scene.
    let mut draws = 0;
    let (servers, shards, held) = loop {
        draws += 1;
        let servers: Vec<String> = [free_port(), free_port()]
            .iter()
            .map(|p| format!("127.0.0.1:{p}"))
            .collect();
        let spec = servers.join(",");
        let shards: Vec<CatalogueShard> = (0..2)
            .map(|index| {
                CatalogueShard::new(Shard { index, count: 2 }, members(&spec, 2).unwrap(), None)
                    .unwrap()
            })
            .collect();
        let held: Vec<Vec<String>> = shards
            .iter()
            .map(|s| ids.iter().filter(|id| s.holds(id)).cloned().collect())
            .collect();
        if held.iter().all(|h| !h.is_empty()) || draws == 20 {
            break (servers, shards, held);
        }
    };
    assert!(
        held.iter().all(|h| !h.is_empty()),
        "both shards hold a scene after {draws} draws of ports: {held:?}"
    );

    let replicas = start_replicas(&scenes_dir, &servers, &[]);
    let listen = free_port();
    let router = start_nginx(&dir, listen, &servers);
    let client = reqwest::Client::new();
    for s in &servers {
        wait_ready(&client, &format!("http://{s}/readyz")).await;
    }
    let front = format!("http://127.0.0.1:{listen}");
    wait_ready(&client, &format!("{front}/healthz")).await;

    // Each replica loaded exactly its shard, and says so.
    for (i, s) in servers.iter().enumerate() {
        let ready = get_json(&client, &format!("http://{s}/readyz")).await;
        assert_eq!(ready["shard"], format!("{i}/2"));
        assert_eq!(ready["scenes"], held[i].len());
        for id in &ids {
            let status = client
                .get(format!("http://{s}/v1/scenes/{id}"))
                .send()
                .await
                .unwrap()
                .status();
            assert_eq!(
                status == 200,
                held[i].contains(id),
                "replica {i}, scene {id}: {status}"
            );
        }
    }

    // The list names the whole catalogue whichever replica answers it: each replica's own scenes
    // with their backend, the others' as remote, from their files' headers.
    for base in servers
        .iter()
        .map(|s| format!("http://{s}"))
        .chain([front.clone()])
    {
        let list = get_json(&client, &format!("{base}/v1/scenes")).await;
        let list = list.as_array().expect("a list of scenes");
        let mut listed: Vec<&str> = list.iter().map(|i| i["id"].as_str().unwrap()).collect();
        listed.sort_unstable();
        let mut all: Vec<&str> = ids.iter().map(String::as_str).collect();
        all.sort_unstable();
        assert_eq!(listed, all, "{base}");
        for info in list {
            assert_eq!(info["receivers"], 29, "{info}");
            assert_eq!(info["cameras"]["top"]["width"], 64);
        }
        let remote = list.iter().filter(|i| i["backend"] == "remote").count();
        assert!(remote > 0 && remote < ids.len(), "{base}: {remote} remote");
    }

    // Through the router every scene answers, from its holder: its info, a render, a session.
    for id in &ids {
        let expected = format!("{}/2", shards.iter().position(|s| s.holds(id)).unwrap());
        let r = client
            .get(format!("{front}/v1/scenes/{id}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{id}");
        assert_eq!(r.headers()["x-relight-shard"], expected.as_str(), "{id}");
        let render = client
            .post(format!("{front}/v1/scenes/{id}/render"))
            .json(&serde_json::json!({
                "lighting": {"kind": "environment", "name": "sunset", "terms": 32},
                "view": {"kind": "preset", "name": "top", "width": 48, "height": 32}
            }))
            .send()
            .await
            .unwrap();
        assert_eq!(render.status(), 200, "{id}: {:?}", render.text().await);
        assert_eq!(render.headers()["x-relight-shard"], expected.as_str());
        assert!(render.bytes().await.unwrap().starts_with(b"\x89PNG"));

        let url = format!("ws://127.0.0.1:{listen}/v1/scenes/{id}/stream");
        let (mut ws, response) = tokio_tungstenite::connect_async(&url).await.unwrap();
        assert_eq!(response.headers()["x-relight-shard"], expected.as_str());
        let send = |v: serde_json::Value| Message::Text(v.to_string().into());
        ws.send(send(
            serde_json::json!({"type": "hello", "protocol_version": 1}),
        ))
        .await
        .unwrap();
        ws.send(send(serde_json::json!({"type": "set_lighting", "seq": 1,
            "lighting": {"kind": "environment", "name": "sunset", "terms": 32}})))
            .await
            .unwrap();
        let frame = loop {
            let m = tokio::time::timeout(Duration::from_secs(30), ws.next())
                .await
                .expect("a frame within 30 s")
                .unwrap()
                .unwrap();
            match m {
                Message::Binary(b) => break FrameHeader::decode(&b).unwrap().0,
                Message::Text(t) => assert!(!t.contains("\"error\""), "{id}: {t}"),
                _ => {}
            }
        };
        assert_eq!(frame.control_seq, 1, "{id}");
    }

    // nginx's hash and the servers' agree beyond the catalogue: ids no replica holds are answered
    // 404 by the replica that would hold them.
    for k in 0..300 {
        let id = format!("unbaked-{k}");
        let r = client
            .get(format!("{front}/v1/scenes/{id}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404);
        let expected = shards.iter().position(|s| s.holds(&id)).unwrap();
        assert_eq!(
            r.headers()["x-relight-shard"],
            format!("{expected}/2").as_str(),
            "{id}: nginx and relight_server::shard disagree"
        );
    }
    // A scene-less request keyed by ?scene= goes to that scene's replica too.
    for id in &ids {
        let r = client
            .get(format!("{front}/v1/environments?scene={id}"))
            .send()
            .await
            .unwrap();
        let expected = shards.iter().position(|s| s.holds(id)).unwrap();
        assert_eq!(
            r.headers()["x-relight-shard"],
            format!("{expected}/2").as_str()
        );
    }
    // An upload keyed by ?scene= is held by that scene's replica, so the scene's renders find it.
    let exr = std::fs::read(repo().join("scenes/assets/envs/studio.exr")).unwrap();
    for id in [&held[0][0], &held[1][0]] {
        let r = client
            .post(format!("{front}/v1/environments?scene={id}"))
            .body(exr.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{id}");
        let uploaded: serde_json::Value = r.json().await.unwrap();
        let render = client
            .post(format!("{front}/v1/scenes/{id}/render"))
            .json(&serde_json::json!({
                "lighting": {"kind": "environment", "name": uploaded["id"], "terms": 16},
                "view": {"kind": "preset", "name": "top", "width": 16, "height": 16}
            }))
            .send()
            .await
            .unwrap();
        assert_eq!(render.status(), 200, "{id}: {:?}", render.text().await);
    }
    // An admin load of another shard's scene is refused by the replica it reached directly.
    let foreign = &held[1][0];
    let r = client
        .post(format!("http://{}/v1/admin/scenes", servers[0]))
        .json(&serde_json::json!({"file": format!("{foreign}.rlt")}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["code"], "not_in_shard", "{body}");
    drop(router);
    drop(replicas);
    std::fs::remove_dir_all(&dir).ok();
}

/// An autoscaled StatefulSet: the ring names three members, at least two run. With two running
/// (nginx lists two) every scene is served; a third added (the reload with three) takes its share
/// and every scene is still served, by its new owner; back to two, likewise. No replica restarts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scaling_between_the_minimum_and_all_members_keeps_every_scene_served() {
    let dir = std::env::temp_dir().join(format!("relight-router-scale-{}", std::process::id()));
    let scenes_dir = dir.join("scenes");
    std::fs::create_dir_all(&scenes_dir).unwrap();
    let plane = common::plane_transport();
    let ids: Vec<String> = (0..24).map(|i| format!("set-{i}")).collect();
    for id in &ids {
        plane.write(&scenes_dir.join(format!("{id}.rlt"))).unwrap();
    }
    let servers: Vec<String> = (0..3)
        .map(|_| format!("127.0.0.1:{}", free_port()))
        .collect();
    let _replicas = start_replicas(&scenes_dir, &servers, &["--min-shards", "2"]);
    // No pooled connections: a connection kept alive across a reload would still be served by
    // an old nginx worker, with the old member list.
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    for s in &servers {
        wait_ready(&client, &format!("http://{s}/readyz")).await;
    }
    let listen = free_port();
    let router = start_nginx(&dir, listen, &servers[..2]);
    let front = format!("http://127.0.0.1:{listen}");
    wait_ready(&client, &format!("{front}/healthz")).await;
    let two = route(&client, &front, &ids).await;
    assert!(two.iter().all(|(status, _)| *status == 200), "{two:?}");
    assert!(two.iter().all(|(_, shard)| shard != "2/3"));
    router.reload(listen, &servers).await;
    let three = route(&client, &front, &ids).await;
    assert!(three.iter().all(|(status, _)| *status == 200), "{three:?}");
    let moved: Vec<usize> = (0..ids.len()).filter(|&i| two[i].1 != three[i].1).collect();
    assert!(!moved.is_empty(), "the third member took no scene of 24");
    assert!(
        moved.iter().all(|&i| three[i].1 == "2/3"),
        "a scene moved between old members"
    );
    router.reload(listen, &servers[..2]).await;
    assert_eq!(route(&client, &front, &ids).await, two);
    drop(router);
    std::fs::remove_dir_all(&dir).ok();
}
