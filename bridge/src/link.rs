//! The Zenoh session of a bridge: peer to peer with the one configured peer, over TCP or
//! (mutual) TLS, on no address it was not given.

use std::path::PathBuf;

/// How this bridge reaches its peer.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LinkArgs {
    /// Accept the peer's connection on this Zenoh endpoint (e.g. `tcp/10.0.0.2:7447`,
    /// `tls/10.0.0.2:7447`). Nothing is listened on unless given; the other side then
    /// `--connect`s to it.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// Connect to the peer at this Zenoh endpoint (retried until it answers).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// TLS: the certificate authority both sides' certificates are signed by (PEM).
    /// With `--tls-cert` and `--tls-key`, the link is mutual TLS: each side proves itself
    /// to the other, and only `tls/` endpoints are allowed.
    #[arg(long, value_name = "FILE", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this side's certificate (PEM), signed by `--tls-ca`.
    #[arg(long, value_name = "FILE", requires = "tls_ca")]
    pub tls_cert: Option<PathBuf>,
    /// TLS: this side's private key (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_ca")]
    pub tls_key: Option<PathBuf>,
    /// Declare the link (and the peer's processes) lost after this long without a word
    /// from the peer, ms (Zenoh's lease; keep-alives go at a quarter of it).
    #[arg(long, default_value_t = 1000, value_name = "MS")]
    pub lease_ms: u64,
}

/// A link option that cannot work, named.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct LinkError(pub String);

impl LinkArgs {
    fn tls(&self) -> bool {
        self.tls_ca.is_some()
    }

    /// Every endpoint checked: one given, of the link's protocol, TLS files readable.
    pub fn check(&self) -> Result<(), LinkError> {
        if self.listen.is_none() && self.connect.is_none() {
            return Err(LinkError("give --listen ENDPOINT on one host and --connect ENDPOINT on the other".into()));
        }
        let want = if self.tls() { "tls/" } else { "tcp/" };
        for (option, endpoint) in [("--listen", &self.listen), ("--connect", &self.connect)] {
            let Some(endpoint) = endpoint else { continue };
            if !endpoint.starts_with(want) {
                let why = if self.tls() { "with --tls-ca the link is TLS" } else { "without --tls-ca the link is TCP" };
                return Err(LinkError(format!("{option} = '{endpoint}': expected {want}HOST:PORT ({why})")));
            }
            let address = &endpoint[want.len()..];
            if address.rsplit_once(':').is_none_or(|(host, port)| host.is_empty() || port.parse::<u16>().is_err()) {
                return Err(LinkError(format!("{option} = '{endpoint}': expected {want}HOST:PORT")));
            }
        }
        for (option, file) in [("--tls-ca", &self.tls_ca), ("--tls-cert", &self.tls_cert), ("--tls-key", &self.tls_key)]
        {
            if let Some(file) = file {
                std::fs::metadata(file).map_err(|e| LinkError(format!("{option} = '{}': {e}", file.display())))?;
            }
        }
        if self.lease_ms < 100 {
            return Err(LinkError(format!("--lease-ms = {}: at least 100 ms", self.lease_ms)));
        }
        Ok(())
    }

    /// The Zenoh config of this link: peer mode, no scouting (multicast or gossip), the
    /// given endpoints only, the lease, TLS files where given.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, LinkError> {
        self.check()?;
        let json = |v: &str| format!("{v:?}");
        let list = |e: &Option<String>| format!("[{}]", e.iter().map(|e| json(e)).collect::<Vec<_>>().join(","));
        let mut settings = vec![
            ("mode", json("peer")),
            ("scouting/multicast/enabled", "false".into()),
            ("scouting/gossip/enabled", "false".into()),
            ("listen/endpoints", list(&self.listen)),
            ("connect/endpoints", list(&self.connect)),
            // Keep retrying a peer that is not up yet or went away (in the background:
            // the session opens at once), soon after it is back.
            ("connect/timeout_ms", "-1".into()),
            ("connect/exit_on_failure", "false".into()),
            ("connect/retry", "{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2 }".into()),
            ("transport/link/tx/lease", self.lease_ms.to_string()),
            ("adminspace/enabled", "false".into()),
        ];
        if let (Some(ca), Some(cert), Some(key)) = (&self.tls_ca, &self.tls_cert, &self.tls_key) {
            let path = |p: &PathBuf| json(&p.display().to_string());
            settings.extend([
                ("transport/link/tls/root_ca_certificate", path(ca)),
                ("transport/link/tls/listen_certificate", path(cert)),
                ("transport/link/tls/listen_private_key", path(key)),
                ("transport/link/tls/connect_certificate", path(cert)),
                ("transport/link/tls/connect_private_key", path(key)),
                ("transport/link/tls/enable_mtls", "true".into()),
            ]);
        }
        let mut config = zenoh::Config::default();
        for (key, value) in settings {
            config.insert_json5(key, &value).map_err(|e| LinkError(format!("zenoh config {key} = {value}: {e}")))?;
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(listen: Option<&str>, connect: Option<&str>) -> LinkArgs {
        LinkArgs {
            listen: listen.map(Into::into),
            connect: connect.map(Into::into),
            lease_ms: 1000,
            ..Default::default()
        }
    }

    #[test]
    fn a_link_listens_only_where_it_is_told() {
        let config = args(None, Some("tcp/10.0.0.2:7447")).zenoh_config().unwrap();
        assert_eq!(config.get_json("listen/endpoints").unwrap().replace(' ', ""), "[]", "no listening by default");
        assert!(config.get_json("connect/endpoints").unwrap().contains("tcp/10.0.0.2:7447"));
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        let config = args(Some("tcp/10.0.0.2:7447"), None).zenoh_config().unwrap();
        assert!(config.get_json("listen/endpoints").unwrap().contains("tcp/10.0.0.2:7447"));
    }

    #[test]
    fn a_bad_endpoint_is_refused_by_name() {
        assert!(args(None, None).check().unwrap_err().to_string().contains("--listen ENDPOINT"));
        let e = args(Some("udp/1.2.3.4:7447"), None).check().unwrap_err().to_string();
        assert!(e.contains("--listen = 'udp/1.2.3.4:7447'") && e.contains("tcp/HOST:PORT"), "{e}");
        let e = args(None, Some("tcp/1.2.3.4:99999")).check().unwrap_err().to_string();
        assert!(e.contains("--connect = 'tcp/1.2.3.4:99999'"), "{e}");
        let mut tls = args(None, Some("tcp/1.2.3.4:7447"));
        (tls.tls_ca, tls.tls_cert, tls.tls_key) =
            (Some("/nonexistent/ca.pem".into()), Some("c".into()), Some("k".into()));
        assert!(tls.check().unwrap_err().to_string().contains("with --tls-ca the link is TLS"));
        tls.connect = Some("tls/1.2.3.4:7447".into());
        assert!(tls.check().unwrap_err().to_string().contains("--tls-ca = '/nonexistent/ca.pem'"));
    }
}
