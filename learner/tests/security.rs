//! Who the learner's gRPC port admits: a shared token, TLS, mutual TLS.
//! Real processes on 127.0.0.1, bounded in time.

mod support;
use proto::v1;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;
use support::procs::*;

/// One test at a time: each keeps both cores busy.
static SERIAL: Mutex<()> = Mutex::new(());

/// With --auth-token-file, gRPC callers without the token (a raw client, one
/// with a wrong token, an actor without one) get UNAUTHENTICATED and are
/// counted; the health service stays open; an actor with the token trains.
#[test]
fn grpc_with_a_token_refuses_other_callers_and_counts_them() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-auth-{}", std::process::id());
    let token = dir.path().join("token");
    std::fs::write(&token, "s3cret-token-for-the-test-0123\n").unwrap();
    let token = token.to_str().unwrap();
    let mut l = learner(dir.path(), &run, &["--max-steps", "5", "--auth-token-file", token]);
    let line = l.wait_for("gRPC on ", Duration::from_secs(60));
    assert!(line.contains("with an auth token"), "{line}");
    let url = url_in(&line);
    let (codes, health) = tokio::runtime::Runtime::new().unwrap().block_on({
        let (url, run) = (url.clone(), run.clone());
        async move {
            let channel = tonic::transport::Endpoint::from_shared(url)
                .unwrap()
                .connect()
                .await
                .unwrap();
            let request = || v1::GetRunConfigRequest {
                run: run.clone(),
                protocol_version: proto::PROTOCOL_VERSION,
                actor_id: None,
            };
            let mut codes = Vec::new();
            let mut bare = v1::learner_client::LearnerClient::new(channel.clone());
            codes.push(bare.get_run_config(request()).await.unwrap_err().code());
            let mut wrong =
                v1::learner_client::LearnerClient::with_interceptor(channel.clone(), |mut r: tonic::Request<()>| {
                    r.metadata_mut()
                        .insert("authorization", "Bearer not-the-token-at-all-123".parse().unwrap());
                    Ok(r)
                });
            codes.push(wrong.get_run_config(request()).await.unwrap_err().code());
            let mut h = tonic_health::pb::health_client::HealthClient::new(channel);
            let check = tonic_health::pb::HealthCheckRequest {
                service: "caadrl.v1.Learner".into(),
            };
            (codes, h.check(check).await.unwrap().into_inner().status)
        }
    });
    assert_eq!(codes, vec![tonic::Code::Unauthenticated; 2]);
    assert_eq!(
        health,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    // An actor without the token gives up at once and says why.
    let mut a = actor(&["--learner", &url, "--run", &run, "--workers", "1"]);
    let (ok, text) = a.finish(Duration::from_secs(30));
    assert!(!ok && text.contains("requires an auth token"), "{text}");
    let mut a = actor(&[
        "--learner",
        &url,
        "--run",
        &run,
        "--workers",
        "1",
        "--auth-token-file",
        token,
    ]);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let _ = a.finish(Duration::from_secs(20));
    let s = summary(dir.path());
    assert_eq!(u(&s, "steps"), 5, "{s}");
    assert_eq!(u(&s["refused_messages"], "unauthenticated"), 3, "{s}");
    let r = runlog::read(&dir.path().join("run.mcap")).unwrap();
    assert!(
        r.events
            .iter()
            .any(|e| e.kind == "refused" && e.reason == "unauthenticated"),
        "{:?}",
        r.events
    );
}

/// A CA, and PEM files in `dir`: `NAME.pem` / `NAME.key` for each leaf it signs.
struct Ca {
    cert: rcgen::Certificate,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Ca {
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params.distinguished_name.push(rcgen::DnType::CommonName, name);
        params.key_usages = vec![
            rcgen::KeyUsagePurpose::KeyCertSign,
            rcgen::KeyUsagePurpose::DigitalSignature,
        ];
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        Ca {
            cert,
            issuer: rcgen::Issuer::new(params, key),
        }
    }

    fn write(&self, dir: &Path, name: &str) {
        std::fs::write(dir.join(format!("{name}.pem")), self.cert.pem()).unwrap();
    }

    /// A leaf for `names`, as server or client.
    fn sign(&self, dir: &Path, name: &str, names: &[&str], server: bool) {
        let mut params =
            rcgen::CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
        params.distinguished_name.push(rcgen::DnType::CommonName, name);
        params.extended_key_usages = vec![if server {
            rcgen::ExtendedKeyUsagePurpose::ServerAuth
        } else {
            rcgen::ExtendedKeyUsagePurpose::ClientAuth
        }];
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        std::fs::write(dir.join(format!("{name}.pem")), cert.pem()).unwrap();
        std::fs::write(dir.join(format!("{name}.key")), key.serialize_pem()).unwrap();
    }
}

/// Mutual TLS: an actor with a certificate from the learner's client CA
/// trains the run; a plain-text actor, one without a client certificate and
/// one whose certificate another CA signed never get in (they keep retrying).
#[test]
fn mutual_tls_admits_only_actors_with_a_certificate_from_the_client_ca() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (ca, rogue) = (Ca::new("caadrl test CA"), Ca::new("someone else"));
    ca.write(d, "ca");
    ca.sign(d, "learner", &["localhost", "127.0.0.1"], true);
    ca.sign(d, "actor", &["actor-1"], false);
    rogue.sign(d, "rogue", &["actor-2"], false);
    let f = |n: &str| d.join(n).to_str().unwrap().to_string();
    let run = format!("t-tls-{}", std::process::id());
    let mut l = learner(
        d,
        &run,
        &[
            "--max-steps",
            "4",
            "--tls-cert",
            &f("learner.pem"),
            "--tls-key",
            &f("learner.key"),
            "--tls-client-ca",
            &f("ca.pem"),
        ],
    );
    let line = l.wait_for("gRPC on ", Duration::from_secs(60));
    assert!(line.contains("over mutual TLS"), "{line}");
    let https = url_in(&line).replace("http://", "https://");
    let base = |url: &str| {
        vec![
            "--learner".to_string(),
            url.into(),
            "--run".into(),
            run.clone(),
            "--workers".into(),
            "1".into(),
        ]
    };
    let with = |url: &str, extra: &[String]| {
        let mut a = base(url);
        a.extend(extra.iter().cloned());
        a
    };
    let strs = |v: Vec<String>| v;
    let mut plain = actor(
        &strs(base(&url_in(&line)))
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>(),
    );
    let no_cert = with(&https, &["--tls-ca".into(), f("ca.pem")]);
    let mut no_cert = actor(&no_cert.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    let rogue_args = with(
        &https,
        &[
            "--tls-ca".into(),
            f("ca.pem"),
            "--tls-cert".into(),
            f("rogue.pem"),
            "--tls-key".into(),
            f("rogue.key"),
        ],
    );
    let mut rogue_actor = actor(&rogue_args.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    for a in [&mut plain, &mut no_cert, &mut rogue_actor] {
        a.wait_for("retrying", Duration::from_secs(30));
    }
    let good = with(
        &https,
        &[
            "--tls-ca".into(),
            f("ca.pem"),
            "--tls-cert".into(),
            f("actor.pem"),
            "--tls-key".into(),
            f("actor.key"),
            "--id".into(),
            "7".into(),
        ],
    );
    let mut good = actor(&good.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let (ok, text) = good.finish(Duration::from_secs(30));
    assert!(ok && text.contains("the run is finished"), "{text}");
    let s = summary(d);
    assert_eq!(u(&s, "steps"), 4, "{s}");
    let actors: Vec<&String> = s["actors"].as_object().unwrap().keys().collect();
    assert_eq!(
        actors,
        vec!["7"],
        "only the actor with a good certificate delivered: {s}"
    );
    for a in [&mut plain, &mut no_cert, &mut rogue_actor] {
        let (_, text) = a.finish(Duration::from_millis(100));
        assert!(
            !text.contains("joining the learner") || text.contains("retrying"),
            "{text}"
        );
        assert!(
            !text.contains("the run is finished"),
            "an actor without a good certificate got in:\n{text}"
        );
    }
}

/// A gRPC peer of another protocol version or run is refused with a message
/// naming both versions (or both runs), and the refusal is final for an actor.
#[test]
fn another_protocol_version_or_run_is_refused_naming_both() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-ver-{}", std::process::id());
    let mut l = learner(dir.path(), &run, &["--max-steps", "100000"]);
    let url = grpc_url(&mut l);
    let refusals = tokio::runtime::Runtime::new().unwrap().block_on({
        let (url, run) = (url.clone(), run.clone());
        async move {
            let mut c = v1::learner_client::LearnerClient::connect(url).await.unwrap();
            let mut out = Vec::new();
            for (version, r) in [
                (proto::PROTOCOL_VERSION + 98, run.clone()),
                (proto::PROTOCOL_VERSION, "other".into()),
            ] {
                let request = v1::GetRunConfigRequest {
                    run: r,
                    protocol_version: version,
                    actor_id: None,
                };
                let s = c.get_run_config(request).await.unwrap_err();
                out.push((s.code(), s.message().to_string()));
            }
            out
        }
    });
    assert_eq!(refusals[0].0, tonic::Code::FailedPrecondition);
    let ours = proto::PROTOCOL_VERSION.to_string();
    let theirs = (proto::PROTOCOL_VERSION + 98).to_string();
    assert!(
        refusals[0].1.contains(&ours) && refusals[0].1.contains(&theirs),
        "{}",
        refusals[0].1
    );
    assert!(
        refusals[1].1.contains("other") && refusals[1].1.contains(&run),
        "{}",
        refusals[1].1
    );
    let mut a = actor(&["--learner", &url, "--run", "other", "--workers", "1"]);
    let (ok, text) = a.finish(Duration::from_secs(30));
    assert!(!ok && text.contains("refused this actor"), "{text}");
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(60));
    assert!(ok, "{text}");
}
