//! TLS on both transports (issue 16, part 6), with a self-signed certificate made here.

use std::sync::Arc;

use crate::helpers::{instance, spawn};

/// A self-signed certificate for localhost and 127.0.0.1, as PEM files in `dir`.
fn certificate(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf, String) {
    let names = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    let made = rcgen::generate_simple_self_signed(names).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, made.cert.pem()).unwrap();
    std::fs::write(&key, made.signing_key.serialize_pem()).unwrap();
    (cert, key, made.cert.pem())
}

#[allow(deprecated)] // the provider the server uses too (mrta-service's tls.rs)
fn ring() -> rustls::crypto::CryptoProvider {
    rustls::crypto::ring::default_provider()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_and_grpc_speak_tls_with_the_given_certificate_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, pem) = certificate(dir.path());
    let s = spawn(|c| {
        c.tls_cert = Some(cert);
        c.tls_key = Some(key);
    });
    let https = s.base.replace("http://", "https://");
    let trusted = ureq::tls::Certificate::from_pem(pem.as_bytes()).unwrap().to_owned();
    let roots = ureq::tls::RootCerts::Specific(Arc::new(vec![trusted]));
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .tls_config(
            ureq::tls::TlsConfig::builder()
                .root_certs(roots)
                .unversioned_rustls_crypto_provider(Arc::new(ring()))
                .build(),
        )
        .build()
        .into();
    let (body, _) = instance("maze-100-c10", 2, 6, 3);
    let rest = tokio::task::spawn_blocking(move || {
        let policies = agent.get(&format!("{https}/v1/policies")).call().unwrap();
        let solved = agent
            .post(&format!("{https}/v1/solve"))
            .content_type("application/json")
            .send(body.to_string())
            .unwrap();
        // plain HTTP on the TLS port gets no answer
        let plain = crate::helpers::agent()
            .get(&format!("{}/v1/policies", https.replace("https://", "http://")))
            .call();
        (policies.status().as_u16(), solved.status().as_u16(), plain.map(|r| r.status().as_u16()).ok())
    })
    .await
    .unwrap();
    assert_eq!(rest.0, 200);
    assert_eq!(rest.1, 200);
    assert!(rest.2.is_none_or(|status| status >= 400), "plain HTTP answered {:?}", rest.2);

    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(pem.as_bytes()))
        .domain_name("localhost");
    let grpcs = s.grpc.replace("http://", "https://");
    let channel = tonic::transport::Endpoint::from_shared(grpcs)
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let r = health.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.unwrap();
    assert_eq!(r.into_inner().status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    // plain gRPC on the TLS port fails
    let plain = tonic::transport::Endpoint::from_shared(s.grpc.clone()).unwrap().connect().await;
    if let Ok(channel) = plain {
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        assert!(health.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.is_err());
    }
}

#[test]
fn a_certificate_without_its_key_or_an_unreadable_one_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, _) = certificate(dir.path());
    let half = mrta_service::ServiceConfig { tls_cert: Some(cert.clone()), ..Default::default() };
    assert!(half.tls().err().unwrap().contains("--tls-key"));
    let swapped =
        mrta_service::ServiceConfig { tls_cert: Some(key), tls_key: Some(cert), ..Default::default() };
    let e = swapped.tls().err().unwrap();
    assert!(e.contains("cert.pem") || e.contains("key.pem"), "{e}");
}
