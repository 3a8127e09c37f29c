//! Which servers the harness may load: loopback ones, and a host the user names explicitly.

use std::net::IpAddr;

use reqwest::Url;

/// Why a target was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum TargetError {
    /// Not an `http://` or `https://` URL with a host.
    #[error("--server {0:?} is not an http:// or https:// URL with a host")]
    InvalidUrl(String),
    /// A host outside the loopback range without `--allow-host` naming it.
    #[error("--server {host} is not a loopback address; load it only on purpose, with --allow-host {host}")]
    NotLoopback {
        /// The host.
        host: String,
    },
}

/// The server's base URL (no trailing slash), once it is loopback or the host `allow_host` names.
pub fn check_target(server: &str, allow_host: Option<&str>) -> Result<Url, TargetError> {
    let url = Url::parse(server).map_err(|_| TargetError::InvalidUrl(server.into()))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err(TargetError::InvalidUrl(server.into()));
    }
    let host = url
        .host_str()
        .ok_or_else(|| TargetError::InvalidUrl(server.into()))?
        .trim_start_matches('[')
        .trim_end_matches(']')
        .to_string();
    let loopback = host.eq_ignore_ascii_case("localhost")
        || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback());
    if !loopback && allow_host.is_none_or(|allowed| !allowed.eq_ignore_ascii_case(&host)) {
        return Err(TargetError::NotLoopback { host });
    }
    Ok(url)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_targets_pass_and_others_need_their_host_named() {
        for ok in [
            "http://127.0.0.1:8080",
            "http://127.3.2.1",
            "http://localhost:8080/",
            "http://[::1]:8080",
        ] {
            assert!(check_target(ok, None).is_ok(), "{ok}");
        }
        assert_eq!(
            check_target("http://10.0.0.5:8080", None),
            Err(TargetError::NotLoopback {
                host: "10.0.0.5".into()
            })
        );
        assert!(matches!(
            check_target("http://relight.example", Some("other.example")),
            Err(TargetError::NotLoopback { .. })
        ));
        assert!(check_target("http://relight.example", Some("relight.example")).is_ok());
        assert!(matches!(
            check_target("ftp://127.0.0.1", None),
            Err(TargetError::InvalidUrl(_))
        ));
        assert!(matches!(
            check_target("127.0.0.1:8080", None),
            Err(TargetError::InvalidUrl(_))
        ));
    }
}
