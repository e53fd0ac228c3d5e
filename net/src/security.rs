//! Security of the links (`--secure`, docs/PROTOCOL.md "Security"): mutual TLS on every link and
//! Zenoh access control by the certificate's common name.
//!
//! Every process holds a certificate of the lab's CA whose common name is its role
//! ([`ROLES`]); with `enable_mtls` a peer without such a certificate cannot finish the TLS
//! handshake, so it never joins. Each process then filters what arrives on each link by the
//! sender's role (Zenoh applies the rules on every unicast link, in peer mode too; a denied put
//! is dropped silently):
//!
//! | what | who may put it |
//! | --- | --- |
//! | `PREFIX/state` | `sim` (or the motion-capture bridge) |
//! | `PREFIX/base/*/cmd` | `coordinator` |
//! | `PREFIX/base/N/applied`, `PREFIX/base/N/status` | `base-N` |
//! | `PREFIX/telemetry/**` | `coordinator` |
//! | `PREFIX/obstacle/*` | `perception` |
//! | liveliness token `PREFIX/alive/sim`, `.../coordinator`, `.../base/N` | that role only |
//! | liveliness token `PREFIX/alive/recorder` | `observer` (a recorder) |
//! | anything above, relayed | `router` |
//!
//! A `router` (the monitor endpoint of a launched run, the lab network's router: `cdpr
//! router`) forwards what its clients put; it is trusted as infrastructure, and applies the
//! same rules to each of its own links, so what it relays was checked against its sender's
//! certificate where it entered.
//!
//! Every role may subscribe and query liveliness under the prefix (an `observer` may only
//! read); what a process sends is not filtered (the receivers judge it).

use serde_json::{Value, json};

/// The roles a certificate can name.
pub const ROLES: [&str; 9] = [
    "sim",
    "coordinator",
    "base-1",
    "base-2",
    "base-3",
    "base-4",
    "perception",
    "observer",
    "router",
];

/// The liveliness key (after the prefix) a role may hold, if any.
fn token_of(role: &str) -> Option<String> {
    match role {
        "sim" | "coordinator" => Some(format!("alive/{role}")),
        // A recorder (an observer) that must hear a run from its start.
        "observer" => Some("alive/recorder".into()),
        _ => role
            .strip_prefix("base-")
            .map(|n| format!("alive/base/{n}")),
    }
}

/// Zenoh's `access_control` configuration for the keys under `prefix`.
pub fn access_control(prefix: &str) -> Value {
    let k = |suffix: &str| format!("{prefix}/{suffix}");
    let mut rules = Vec::new();
    let mut policies = Vec::new();
    let mut allow =
        |id: String, messages: &[&str], flow: &str, keys: Vec<String>, who: Vec<&str>| {
            rules.push(json!({
                "id": id,
                "messages": messages,
                "flows": [flow],
                "permission": "allow",
                "key_exprs": keys,
            }));
            policies.push(json!({ "id": format!("{id}-policy"), "rules": [id], "subjects": who }));
        };
    allow(
        "state".into(),
        &["put"],
        "ingress",
        vec![k("state")],
        vec!["sim"],
    );
    allow(
        "commands".into(),
        &["put"],
        "ingress",
        vec![k("base/*/cmd"), k("telemetry/**")],
        vec!["coordinator"],
    );
    for n in 1..=4 {
        let role = ["base-1", "base-2", "base-3", "base-4"][n - 1];
        allow(
            format!("{role}-reports"),
            &["put"],
            "ingress",
            vec![
                k(&format!("base/{n}/applied")),
                k(&format!("base/{n}/status")),
            ],
            vec![role],
        );
    }
    allow(
        "obstacles".into(),
        &["put"],
        "ingress",
        vec![k("obstacle/*")],
        vec!["perception"],
    );
    for role in ROLES {
        if let Some(t) = token_of(role) {
            allow(
                format!("{role}-token"),
                &["liveliness_token"],
                "ingress",
                vec![k(&t)],
                vec![role],
            );
        }
    }
    allow(
        "relay".into(),
        &["put", "liveliness_token"],
        "ingress",
        vec![k("**")],
        vec!["router"],
    );
    allow(
        "read".into(),
        &[
            "declare_subscriber",
            "declare_liveliness_subscriber",
            "liveliness_query",
            "reply",
        ],
        "ingress",
        vec![k("**")],
        ROLES.to_vec(),
    );
    allow(
        "send".into(),
        &[
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
            "declare_liveliness_subscriber",
            "liveliness_query",
        ],
        "egress",
        vec![k("**")],
        ROLES.to_vec(),
    );
    let subjects: Vec<Value> = ROLES
        .iter()
        .map(|r| json!({ "id": r, "cert_common_names": [r] }))
        .collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_role_may_put_only_its_own_keys() {
        let acl = access_control("cdpr/lab-a");
        let policies = acl["policies"].as_array().unwrap();
        let rules = acl["rules"].as_array().unwrap();
        let puts_of = |role: &str| -> Vec<String> {
            let mut keys = Vec::new();
            for p in policies {
                if !p["subjects"].as_array().unwrap().iter().any(|s| s == role) {
                    continue;
                }
                for id in p["rules"].as_array().unwrap() {
                    let r = rules.iter().find(|r| &r["id"] == id).unwrap();
                    let ingress_put = r["messages"].as_array().unwrap().iter().any(|m| m == "put")
                        && r["flows"] == json!(["ingress"]);
                    if ingress_put {
                        keys.extend(
                            r["key_exprs"]
                                .as_array()
                                .unwrap()
                                .iter()
                                .map(|k| k.as_str().unwrap().to_string()),
                        );
                    }
                }
            }
            keys
        };
        assert_eq!(puts_of("sim"), ["cdpr/lab-a/state"]);
        assert_eq!(
            puts_of("coordinator"),
            ["cdpr/lab-a/base/*/cmd", "cdpr/lab-a/telemetry/**"]
        );
        assert_eq!(
            puts_of("base-2"),
            ["cdpr/lab-a/base/2/applied", "cdpr/lab-a/base/2/status"]
        );
        assert_eq!(puts_of("perception"), ["cdpr/lab-a/obstacle/*"]);
        assert!(puts_of("observer").is_empty());
        assert_eq!(puts_of("router"), ["cdpr/lab-a/**"]);
        assert_eq!(acl["default_permission"], "deny");
        // Zenoh takes it.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.to_string()).unwrap();
    }
}
