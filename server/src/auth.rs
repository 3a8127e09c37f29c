//! API keys: bearer tokens with scopes, allowed scenes and a session quota.
//!
//! Keys come from a TOML file (`relight serve --keys FILE`) or the `RELIGHT_API_KEYS` environment
//! variable holding the same text:
//!
//! ```toml
//! [[keys]]
//! name = "studio-pipeline"
//! token = "a long random string"
//! scopes = ["render", "upload"]   # render, upload, admin
//! scenes = ["*"]                  # scene ids, or "*" for all
//! max_sessions = 4                # concurrent WebSocket sessions
//! ```
//!
//! Without keys the server accepts every request but binds only to loopback.

use std::collections::HashMap;
use std::sync::Mutex;

use serde::Deserialize;
use sha2::{Digest, Sha256};

/// What a key may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scope {
    /// Read scenes and render them (HTTP and WebSocket).
    Render,
    /// Upload environments.
    Upload,
    /// Load and unload scenes.
    Admin,
}

/// One key as configured.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApiKey {
    /// Name for logs and quotas.
    pub name: String,
    /// The bearer token.
    pub token: String,
    /// Granted scopes.
    pub scopes: Vec<Scope>,
    /// Scene ids it may use (`"*"` for all).
    #[serde(default = "all_scenes")]
    pub scenes: Vec<String>,
    /// Concurrent WebSocket sessions.
    #[serde(default = "default_sessions")]
    pub max_sessions: u32,
}

fn all_scenes() -> Vec<String> {
    vec!["*".into()]
}
fn default_sessions() -> u32 {
    8
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyFile {
    keys: Vec<ApiKey>,
}

/// Why a request was not authorized.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No token, or an unknown one (401).
    #[error("missing or unknown API key")]
    Unauthorized,
    /// The key lacks the scope or the scene (403).
    #[error("this API key may not {0}")]
    Forbidden(String),
    /// The key's session quota is used up (429).
    #[error("API key {name:?} already has {max} sessions open")]
    TooManySessions { name: String, max: u32 },
}

/// The configured keys and their open sessions.
#[derive(Debug)]
pub struct Auth {
    keys: Vec<(ApiKey, [u8; 32])>,
    sessions: Mutex<HashMap<String, u32>>,
}

impl Auth {
    /// Parses a key file's text.
    pub fn parse(text: &str) -> Result<Self, String> {
        let file: KeyFile = toml::from_str(text).map_err(|e| e.to_string())?;
        if file.keys.is_empty() {
            return Err("the key file lists no keys".into());
        }
        for k in &file.keys {
            if k.token.len() < 16 {
                return Err(format!(
                    "key {:?}: tokens must be at least 16 characters",
                    k.name
                ));
            }
        }
        Ok(Self {
            keys: file
                .keys
                .into_iter()
                .map(|k| {
                    let d = Sha256::digest(k.token.as_bytes()).into();
                    (k, d)
                })
                .collect(),
            sessions: Mutex::default(),
        })
    }

    /// The key a token names. Compares digests, so timing does not reveal a token's prefix.
    fn key(&self, token: Option<&str>) -> Result<&ApiKey, AuthError> {
        let token = token.ok_or(AuthError::Unauthorized)?;
        let d: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        self.keys
            .iter()
            .find(|(_, kd)| *kd == d)
            .map(|(k, _)| k)
            .ok_or(AuthError::Unauthorized)
    }

    /// Checks that `token` grants `scope` (and `scene`, when given); returns the key's name.
    pub fn authorize(
        &self,
        token: Option<&str>,
        scope: Scope,
        scene: Option<&str>,
    ) -> Result<String, AuthError> {
        let key = self.key(token)?;
        if !key.scopes.contains(&scope) {
            return Err(AuthError::Forbidden(format!("{scope:?}").to_lowercase()));
        }
        if let Some(scene) = scene {
            if !key.scenes.iter().any(|s| s == "*" || s == scene) {
                return Err(AuthError::Forbidden(format!("use scene {scene:?}")));
            }
        }
        Ok(key.name.clone())
    }

    /// Opens a session for key `name`, within its quota.
    pub fn open_session(&self, name: &str) -> Result<(), AuthError> {
        let max = self
            .keys
            .iter()
            .find(|(k, _)| k.name == name)
            .map_or(0, |(k, _)| k.max_sessions);
        let mut open = self.sessions.lock().unwrap();
        let n = open.entry(name.to_string()).or_default();
        if *n >= max {
            return Err(AuthError::TooManySessions {
                name: name.to_string(),
                max,
            });
        }
        *n += 1;
        Ok(())
    }

    /// Fails with [`AuthError::TooManySessions`] when key `name` could not open one more session now.
    pub fn check_session_capacity(&self, name: &str) -> Result<(), AuthError> {
        let max = self
            .keys
            .iter()
            .find(|(k, _)| k.name == name)
            .map_or(0, |(k, _)| k.max_sessions);
        if self
            .sessions
            .lock()
            .unwrap()
            .get(name)
            .copied()
            .unwrap_or(0)
            < max
        {
            Ok(())
        } else {
            Err(AuthError::TooManySessions {
                name: name.to_string(),
                max,
            })
        }
    }

    /// Closes a session opened with [`Auth::open_session`].
    pub fn close_session(&self, name: &str) {
        if let Some(n) = self.sessions.lock().unwrap().get_mut(name) {
            *n = n.saturating_sub(1);
        }
    }
}

/// The bearer token of an `Authorization` header value.
pub fn bearer(value: Option<&str>) -> Option<&str> {
    value.and_then(|v| v.strip_prefix("Bearer ")).map(str::trim)
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEYS: &str = r#"
[[keys]]
name = "studio"
token = "studio-token-0123456789"
scopes = ["render"]
scenes = ["bunny"]
max_sessions = 1
[[keys]]
name = "ops"
token = "ops-token-0123456789ab"
scopes = ["render", "upload", "admin"]
"#;

    #[test]
    fn scopes_scenes_and_quotas() {
        let a = Auth::parse(KEYS).unwrap();
        assert_eq!(
            a.authorize(None, Scope::Render, None),
            Err(AuthError::Unauthorized)
        );
        assert_eq!(
            a.authorize(Some("nope"), Scope::Render, None),
            Err(AuthError::Unauthorized)
        );
        assert_eq!(
            a.authorize(
                Some("studio-token-0123456789"),
                Scope::Render,
                Some("bunny")
            )
            .unwrap(),
            "studio"
        );
        assert!(matches!(
            a.authorize(
                Some("studio-token-0123456789"),
                Scope::Render,
                Some("teapot")
            ),
            Err(AuthError::Forbidden(_))
        ));
        assert!(matches!(
            a.authorize(Some("studio-token-0123456789"), Scope::Upload, None),
            Err(AuthError::Forbidden(_))
        ));
        assert_eq!(
            a.authorize(
                Some("ops-token-0123456789ab"),
                Scope::Admin,
                Some("anything")
            )
            .unwrap(),
            "ops"
        );
        a.open_session("studio").unwrap();
        assert!(matches!(
            a.open_session("studio"),
            Err(AuthError::TooManySessions { max: 1, .. })
        ));
        a.close_session("studio");
        a.open_session("studio").unwrap();
        assert!(Auth::parse("[[keys]]\nname='x'\ntoken='short'\nscopes=[]").is_err());
        assert_eq!(bearer(Some("Bearer abc")), Some("abc"));
        assert_eq!(bearer(Some("Basic abc")), None);
    }
}
