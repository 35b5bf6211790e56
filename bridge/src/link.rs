//! The Zenoh session of a bridge: peer to peer with the one configured peer, over TCP or
//! (mutual) TLS, on no address it was not given. The options themselves
//! ([`LinkArgs`]) live in the message crate, where the launcher reads them too.

use cdhrm_shared::hosts::{LinkArgs, LinkError};
use std::path::PathBuf;

/// The Zenoh config of this link: peer mode, no scouting (multicast or gossip), the
/// given endpoints only, the lease, TLS files where given.
pub fn zenoh_config(link: &LinkArgs) -> Result<zenoh::Config, LinkError> {
    link.check()?;
    let json = |v: &str| format!("{v:?}");
    let list = |e: &Option<String>| format!("[{}]", e.iter().map(|e| json(e)).collect::<Vec<_>>().join(","));
    let mut settings = vec![
        ("mode", json("peer")),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", list(&link.listen)),
        ("connect/endpoints", list(&link.connect)),
        // Keep retrying a peer that is not up yet or went away (in the background:
        // the session opens at once), soon after it is back.
        ("connect/timeout_ms", "-1".into()),
        ("connect/exit_on_failure", "false".into()),
        ("connect/retry", "{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2 }".into()),
        ("transport/link/tx/lease", link.lease_ms.to_string()),
        ("adminspace/enabled", "false".into()),
    ];
    if let (Some(ca), Some(cert), Some(key)) = (&link.tls_ca, &link.tls_cert, &link.tls_key) {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn args(listen: Option<&str>, connect: Option<&str>) -> LinkArgs {
        LinkArgs::tcp(listen.map(Into::into), connect.map(Into::into))
    }

    #[test]
    fn a_link_listens_only_where_it_is_told() {
        let config = zenoh_config(&args(None, Some("tcp/10.0.0.2:7447"))).unwrap();
        assert_eq!(config.get_json("listen/endpoints").unwrap().replace(' ', ""), "[]", "no listening by default");
        assert!(config.get_json("connect/endpoints").unwrap().contains("tcp/10.0.0.2:7447"));
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        let config = zenoh_config(&args(Some("tcp/10.0.0.2:7447"), None)).unwrap();
        assert!(config.get_json("listen/endpoints").unwrap().contains("tcp/10.0.0.2:7447"));
    }
}
