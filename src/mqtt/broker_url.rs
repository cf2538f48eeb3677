//! The broker address: `mqtt://[user:pass@]host[:port]` (plain TCP, default
//! port 1883) or `mqtts://...` (TLS, default port 8883). Parsed here because
//! rumqttc's own URL support is behind a feature we leave off. Pure.
//!
//! User and password are taken literally (no percent-decoding), so they
//! cannot contain `@`, `:` (user) or `/`.

/// A parsed broker address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BrokerUrl {
    /// `true` for `mqtts://`.
    pub tls: bool,
    /// Host name or IP address (IPv6 without its brackets).
    pub host: String,
    /// TCP port.
    pub port: u16,
    /// `(user, password)` when the URL names them.
    pub credentials: Option<(String, String)>,
}

/// Why a broker URL was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("broker url {url:?}: {expected}")]
pub struct UrlError {
    /// The URL as given.
    pub url: String,
    /// What was expected.
    pub expected: &'static str,
}

impl BrokerUrl {
    /// Parses `url`.
    pub fn parse(url: &str) -> Result<Self, UrlError> {
        let error = |expected| UrlError { url: url.to_owned(), expected };
        let (tls, rest) = if let Some(rest) = url.strip_prefix("mqtt://") {
            (false, rest)
        } else if let Some(rest) = url.strip_prefix("mqtts://") {
            (true, rest)
        } else {
            return Err(error("expected the scheme mqtt:// or mqtts://"));
        };
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.contains('/') || rest.contains('?') {
            return Err(error("expected no path or query after host:port"));
        }
        let (credentials, authority) = match rest.rsplit_once('@') {
            Some((userinfo, authority)) => {
                let (user, password) = userinfo.split_once(':').unwrap_or((userinfo, ""));
                if user.is_empty() {
                    return Err(error("expected a user name before '@'"));
                }
                (Some((user.to_owned(), password.to_owned())), authority)
            }
            None => (None, rest),
        };
        let (host, port) = if let Some(bracketed) = authority.strip_prefix('[') {
            let (host, after) = bracketed.split_once(']').ok_or_else(|| error("expected ']' after an IPv6 address"))?;
            let port = match after {
                "" => None,
                _ => Some(after.strip_prefix(':').ok_or_else(|| error("expected ':port' after ']'"))?),
            };
            (host, port)
        } else {
            match authority.split_once(':') {
                Some((host, port)) => (host, Some(port)),
                None => (authority, None),
            }
        };
        if host.is_empty() {
            return Err(error("expected a host"));
        }
        let port = match port {
            Some(port) => {
                port.parse::<u16>().ok().filter(|p| *p != 0).ok_or_else(|| error("expected a port 1..65535"))?
            }
            None if tls => 8883,
            None => 1883,
        };
        Ok(BrokerUrl { tls, host: host.to_owned(), port, credentials })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_and_tls_urls_parse_with_default_ports() {
        let url = BrokerUrl::parse("mqtt://127.0.0.1").unwrap();
        assert_eq!((url.tls, url.host.as_str(), url.port, url.credentials), (false, "127.0.0.1", 1883, None));
        let url = BrokerUrl::parse("mqtts://broker.example.com/").unwrap();
        assert_eq!((url.tls, url.host.as_str(), url.port), (true, "broker.example.com", 8883));
    }

    #[test]
    fn credentials_ports_and_ipv6_parse() {
        let url = BrokerUrl::parse("mqtt://drone:s3cret@10.0.0.2:1884").unwrap();
        assert_eq!(url.credentials, Some(("drone".into(), "s3cret".into())));
        assert_eq!((url.host.as_str(), url.port), ("10.0.0.2", 1884));
        let url = BrokerUrl::parse("mqtts://[::1]:8884").unwrap();
        assert_eq!((url.host.as_str(), url.port), ("::1", 8884));
    }

    #[test]
    fn bad_urls_are_refused_saying_what_was_expected() {
        for bad in ["tcp://host", "mqtt://", "mqtt://host:0", "mqtt://host:99999", "mqtt://host/path", "mqtt://@host"] {
            let error = BrokerUrl::parse(bad).unwrap_err();
            assert!(error.to_string().contains("expected"), "{bad}: {error}");
        }
    }
}
