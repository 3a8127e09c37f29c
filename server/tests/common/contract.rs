//! The API's contract: the OpenAPI document checked against the OpenAPI 3.1 schema, and real
//! responses checked against the document.

use serde_json::Value;

/// The OpenAPI Initiative's schema for 3.1 documents (see `tests/data/README.md`).
const OPENAPI_31_SCHEMA: &str = include_str!("../data/openapi-3.1-schema.json");

/// Every way `doc` breaks the OpenAPI 3.1 schema, as `path: message` lines.
pub fn openapi_schema_errors(doc: &Value) -> Vec<String> {
    let schema: Value = serde_json::from_str(OPENAPI_31_SCHEMA).unwrap();
    let validator = jsonschema::validator_for(&schema).expect("the OpenAPI 3.1 schema compiles");
    validator
        .iter_errors(doc)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect()
}

/// The document's operations, to check responses against.
pub struct Contract {
    doc: Value,
}

impl Contract {
    pub fn new(doc: Value) -> Self {
        Self { doc }
    }

    /// Checks one real response: its status is documented for the operation, its content type is
    /// one the document gives that status (and a response documented without content has an
    /// empty body), and a JSON or NDJSON body validates against the documented schema. Panics
    /// with what disagrees.
    pub fn check(
        &self,
        method: &str,
        url_path: &str,
        status: u16,
        content_type: &str,
        body: &[u8],
    ) {
        let path = url_path.split('?').next().unwrap();
        let Some((template, operation)) = self.operation(method, path) else {
            // A route the document does not have answers 404 with an error body.
            assert_eq!(
                status, 404,
                "{method} {path} is not in the OpenAPI document"
            );
            let error = serde_json::json!({"responses": {"404": {"description": "no such route",
                "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}}}});
            return Self::check_response(
                &self.doc,
                &format!("{method} {path}"),
                &error,
                status,
                content_type,
                body,
            );
        };
        Self::check_response(
            &self.doc,
            &format!("{method} {template}"),
            operation,
            status,
            content_type,
            body,
        );
    }

    /// Checks `value` against the document's component schema `name` (the WebSocket messages,
    /// which no route's responses describe). Panics with what disagrees.
    pub fn check_component(&self, name: &str, value: &Value) {
        assert!(
            self.doc["components"]["schemas"].get(name).is_some(),
            "no {name} in the document's components"
        );
        let schema = serde_json::json!({"$ref": format!("#/components/schemas/{name}")});
        validate(&self.doc, &schema, name, std::slice::from_ref(value));
    }

    fn check_response(
        doc: &Value,
        operation_name: &str,
        operation: &Value,
        status: u16,
        content_type: &str,
        body: &[u8],
    ) {
        let what = format!("{operation_name} → {status}");
        let response = operation["responses"]
            .get(status.to_string())
            .unwrap_or_else(|| panic!("{what}: status not documented"));
        let media = content_type.split(';').next().unwrap().trim();
        let Some(content) = response.get("content").and_then(Value::as_object) else {
            assert!(
                body.is_empty(),
                "{what}: a {media} body of {} bytes, documented without content",
                body.len()
            );
            return;
        };
        let entry = content.get(media).unwrap_or_else(|| {
            panic!(
                "{what}: content type {media:?}, documented {:?}",
                content.keys().collect::<Vec<_>>()
            )
        });
        let Some(schema) = entry.get("schema") else {
            return;
        };
        let values: Vec<Value> = match media {
            "application/json" => vec![serde_json::from_slice(body)
                .unwrap_or_else(|e| panic!("{what}: body is not JSON: {e}"))],
            "application/x-ndjson" => std::str::from_utf8(body)
                .unwrap()
                .lines()
                .filter(|l| !l.is_empty())
                .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{what}: {e}: {l}")))
                .collect(),
            _ => return,
        };
        validate(doc, schema, &what, &values);
    }

    fn operation(&self, method: &str, path: &str) -> Option<(&str, &Value)> {
        let segments: Vec<&str> = path.split('/').collect();
        self.doc["paths"]
            .as_object()?
            .iter()
            .find_map(|(template, item)| {
                let pattern: Vec<&str> = template.split('/').collect();
                let matches = pattern.len() == segments.len()
                    && pattern
                        .iter()
                        .zip(&segments)
                        .all(|(p, s)| p == s || (p.starts_with('{') && p.ends_with('}')));
                let operation = item.get(method.to_ascii_lowercase())?;
                matches.then_some((template.as_str(), operation))
            })
    }
}

/// Validates each of `values` against `schema`, one of `doc`'s (its `$ref`s resolved against the
/// document's components). Panics with what disagrees, naming it `what`.
fn validate(doc: &Value, schema: &Value, what: &str, values: &[Value]) {
    let mut rooted = schema.clone();
    if let Value::Object(map) = &mut rooted {
        map.insert("components".into(), doc["components"].clone());
    } else {
        panic!("{what}: schema is not an object");
    }
    let validator = jsonschema::validator_for(&rooted)
        .unwrap_or_else(|e| panic!("{what}: documented schema does not compile: {e}"));
    for value in values {
        let errors: Vec<String> = validator
            .iter_errors(value)
            .map(|e| format!("{}: {e}", e.instance_path()))
            .collect();
        assert!(
            errors.is_empty(),
            "{what}: disagrees with the document:\n  {}\nvalue: {value}",
            errors.join("\n  ")
        );
    }
}

/// The server's own document (what `GET /v1/openapi.json` serves), read once.
pub fn served() -> &'static Contract {
    static SERVED: std::sync::OnceLock<Contract> = std::sync::OnceLock::new();
    SERVED.get_or_init(|| {
        let doc = <relight_server::http::ApiDoc as utoipa::OpenApi>::openapi();
        Contract::new(serde_json::to_value(doc).expect("the document serializes"))
    })
}

/// `send` for a test's requests, with every response checked against [`served`] before the
/// test sees it (the whole body is read first, then handed back unchanged).
pub trait SendChecked {
    fn checked(self) -> impl std::future::Future<Output = reqwest::Result<reqwest::Response>>;
}

impl SendChecked for reqwest::RequestBuilder {
    async fn checked(self) -> reqwest::Result<reqwest::Response> {
        let (client, request) = self.build_split();
        let request = request?;
        let (method, path) = (
            request.method().to_string(),
            request.url().path().to_string(),
        );
        let r = client.execute(request).await?;
        let (status, headers, version) = (r.status(), r.headers().clone(), r.version());
        let body = r.bytes().await?;
        let content_type = headers
            .get("content-type")
            .map_or("", |v| v.to_str().unwrap_or_default());
        served().check(&method, &path, status.as_u16(), content_type, &body);
        let mut response = axum::http::Response::new(body);
        *response.status_mut() = status;
        *response.headers_mut() = headers;
        *response.version_mut() = version;
        Ok(reqwest::Response::from(response))
    }
}

/// The WebSocket counterpart of [`SendChecked`], for a test's sessions: control messages sent and
/// text messages received are each checked against [`served`]'s `ControlMessage` and
/// `ServerMessage` components (binary frames pass unchecked; their header is the protocol
/// crate's). A test's deliberately bad messages go through the plain `send`.
pub trait WsChecked {
    /// Checks `message` against `ControlMessage`, then sends it.
    fn send_checked(
        &mut self,
        message: Value,
    ) -> impl std::future::Future<Output = Result<(), tokio_tungstenite::tungstenite::Error>>;
    /// The next message; a text one is checked against `ServerMessage` first.
    fn next_checked(
        &mut self,
    ) -> impl std::future::Future<
        Output = Option<
            Result<tokio_tungstenite::tungstenite::Message, tokio_tungstenite::tungstenite::Error>,
        >,
    >;
}

impl<S> WsChecked for S
where
    S: futures_util::Sink<
            tokio_tungstenite::tungstenite::Message,
            Error = tokio_tungstenite::tungstenite::Error,
        > + futures_util::Stream<
            Item = Result<
                tokio_tungstenite::tungstenite::Message,
                tokio_tungstenite::tungstenite::Error,
            >,
        > + Unpin,
{
    async fn send_checked(
        &mut self,
        message: Value,
    ) -> Result<(), tokio_tungstenite::tungstenite::Error> {
        use futures_util::SinkExt;
        served().check_component("ControlMessage", &message);
        self.send(tokio_tungstenite::tungstenite::Message::Text(
            message.to_string().into(),
        ))
        .await
    }

    async fn next_checked(
        &mut self,
    ) -> Option<
        Result<tokio_tungstenite::tungstenite::Message, tokio_tungstenite::tungstenite::Error>,
    > {
        use futures_util::StreamExt;
        let m = self.next().await;
        if let Some(Ok(tokio_tungstenite::tungstenite::Message::Text(t))) = &m {
            let value: Value =
                serde_json::from_str(t).expect("the server's text messages are JSON");
            served().check_component("ServerMessage", &value);
        }
        m
    }
}
