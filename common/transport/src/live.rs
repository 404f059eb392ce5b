//! The live view's server: Foxglove's WebSocket protocol (the Foxglove SDK's
//! server) on a port of the learner, serving the channels of one Foxglove
//! context (the run's `runlog::live::LiveTopics`).
//!
//! With an auth token (the gRPC one), a gate stands in front: it reads each
//! connection's HTTP upgrade request and passes on only those that carry the
//! token, as `?token=TOKEN` in the URL (what Foxglove's "Open connection"
//! dialog can send) or as `Authorization: Bearer TOKEN`; the others get
//! `401` and are closed. The SDK's server then listens on a loopback port of
//! its own, which only the gate connects to.

use foxglove::websocket::ServerListener;
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Where and for whom the live view is served.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    pub bind: String,
    /// 0: any free port (see [`LiveServer::address`]).
    pub port: u16,
    /// Admit only connections that present this token.
    pub token: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("live view: cannot listen on {address} ({message}); choose another --live port, or 0 for any free one")]
    Bind { address: String, message: String },
}

/// A running live view; dropping it leaves it running until the runtime ends.
pub struct LiveServer {
    address: SocketAddr,
    server: WebSocketServerHandle,
    gate: Option<tokio::task::JoinHandle<()>>,
}

/// The longest an upgrade request may take to arrive, and its largest size.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);
const MAX_HEAD: usize = 16 * 1024;

/// Starts serving `context` as `options` say, telling `listener` of
/// subscriptions; call inside a tokio runtime.
pub async fn serve(
    context: &Arc<Context>,
    listener: Option<Arc<dyn ServerListener>>,
    options: LiveOptions,
) -> Result<LiveServer, LiveError> {
    let start = |bind: &str, port: u16| {
        let server = WebSocketServer::new().name("caadrl learner").context(context);
        match &listener {
            Some(l) => server.listener(l.clone()),
            None => server,
        }
        .bind(bind, port)
        .start()
    };
    let bind_error = |address: String, e: &dyn std::fmt::Display| LiveError::Bind {
        address,
        message: e.to_string(),
    };
    let Some(token) = options.token else {
        let address = format!("{}:{}", options.bind, options.port);
        let server = start(&options.bind, options.port)
            .await
            .map_err(|e| bind_error(address.clone(), &e))?;
        let address = resolve(&options.bind, server.port()).map_err(|e| bind_error(address, &e))?;
        return Ok(LiveServer {
            address,
            server,
            gate: None,
        });
    };
    let address = format!("{}:{}", options.bind, options.port);
    let gate_listener = TcpListener::bind(&address)
        .await
        .map_err(|e| bind_error(address.clone(), &e))?;
    let public = gate_listener.local_addr().map_err(|e| bind_error(address, &e))?;
    let server = start("127.0.0.1", 0)
        .await
        .map_err(|e| bind_error("127.0.0.1:0".into(), &e))?;
    let inner = SocketAddr::from(([127, 0, 0, 1], server.port()));
    let token: Arc<str> = token.into();
    let gate = tokio::spawn(async move {
        loop {
            let Ok((conn, _)) = gate_listener.accept().await else {
                continue;
            };
            tokio::spawn(admit(conn, inner, token.clone()));
        }
    });
    Ok(LiveServer {
        address: public,
        server,
        gate: Some(gate),
    })
}

fn resolve(bind: &str, port: u16) -> std::io::Result<SocketAddr> {
    use std::net::ToSocketAddrs;
    (bind, port)
        .to_socket_addrs()?
        .next()
        .ok_or_else(|| std::io::Error::other(format!("{bind} resolves to no address")))
}

impl LiveServer {
    /// The address clients connect to (`ws://ADDRESS`).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Whether connections must present the auth token (a gate stands in front).
    pub fn needs_token(&self) -> bool {
        self.gate.is_some()
    }

    /// Stops accepting and closes every client's connection.
    pub async fn stop(self) {
        if let Some(gate) = self.gate {
            gate.abort();
        }
        self.server.stop().wait().await;
    }
}

/// Passes `conn` on to the server at `inner` when its upgrade request carries
/// `token`; otherwise answers 401 and closes it.
async fn admit(mut conn: TcpStream, inner: SocketAddr, token: Arc<str>) {
    let Ok(Some(head)) = tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut conn)).await else {
        return;
    };
    if !carries_token(&head, &token) {
        let body = "this learner's live view needs its auth token: connect to ws://HOST:PORT/?token=TOKEN\n";
        let answer = format!(
            "HTTP/1.1 401 Unauthorized\r\ncontent-type: text/plain\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
        let _ = conn.write_all(answer.as_bytes()).await;
        let _ = conn.shutdown().await;
        return;
    }
    let Ok(mut server) = TcpStream::connect(inner).await else {
        return;
    };
    if server.write_all(&head).await.is_ok() {
        let _ = tokio::io::copy_bidirectional(&mut conn, &mut server).await;
    }
}

/// Reads up to the end of the HTTP head (and whatever came with it); `None`
/// for a connection that closes first or sends more than [`MAX_HEAD`].
async fn read_head(conn: &mut TcpStream) -> Option<Vec<u8>> {
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 2048];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = conn.read(&mut buf).await.ok()?;
        if n == 0 || head.len() + n > MAX_HEAD {
            return None;
        }
        head.extend_from_slice(&buf[..n]);
    }
    Some(head)
}

/// Whether an HTTP request head presents `token`, in the query of its target
/// (`token=`, percent-encoded as URLs are) or as a bearer token.
fn carries_token(head: &[u8], token: &str) -> bool {
    let text = String::from_utf8_lossy(head);
    let mut lines = text.split("\r\n");
    let target = lines.next().and_then(|l| l.split(' ').nth(1)).unwrap_or("");
    let in_query = target
        .split_once('?')
        .map(|(_, q)| q)
        .unwrap_or("")
        .split('&')
        .filter_map(|kv| kv.strip_prefix("token="))
        .any(|v| crate::grpc::same_secret(percent_decode(v).as_bytes(), token.as_bytes()));
    let in_header = lines.take_while(|l| !l.is_empty()).any(|l| {
        l.split_once(':').is_some_and(|(name, value)| {
            name.trim().eq_ignore_ascii_case("authorization")
                && value
                    .trim()
                    .strip_prefix("Bearer ")
                    .is_some_and(|v| crate::grpc::same_secret(v.trim().as_bytes(), token.as_bytes()))
        })
    });
    in_query || in_header
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (b'+', ..) => {
                out.push(b' ');
                i += 1;
            }
            (c, ..) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "s3cret-token-of-20+&";

    fn head(target: &str, headers: &str) -> Vec<u8> {
        format!("GET {target} HTTP/1.1\r\nhost: x\r\n{headers}\r\n").into_bytes()
    }

    #[test]
    fn the_token_is_found_in_the_query_or_as_a_bearer_and_nowhere_else() {
        assert!(carries_token(&head("/?token=s3cret-token-of-20%2B%26", ""), TOKEN));
        assert!(carries_token(
            &head("/?a=1&token=s3cret-token-of-20%2b%26&b", ""),
            TOKEN
        ));
        assert!(carries_token(
            &head("/", "Authorization: Bearer s3cret-token-of-20+&\r\n"),
            TOKEN
        ));
        assert!(!carries_token(&head("/", ""), TOKEN));
        assert!(!carries_token(&head("/?token=s3cret-token-of-2", ""), TOKEN));
        assert!(!carries_token(&head("/?xtoken=s3cret-token-of-20%2B%26", ""), TOKEN));
        // The token in a header of another name, or in the body, admits nothing.
        assert!(!carries_token(&head("/", "x-token: s3cret-token-of-20+&\r\n"), TOKEN));
        assert!(!carries_token(b"garbage\r\n\r\ns3cret-token-of-20+&", TOKEN));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_gate_answers_401_without_the_token_and_passes_the_handshake_with_it() {
        let ctx = Context::new();
        let server = serve(
            &ctx,
            None,
            LiveOptions {
                bind: "127.0.0.1".into(),
                port: 0,
                token: Some(TOKEN.into()),
            },
        )
        .await
        .unwrap();
        let upgrade = |target: &str| {
            format!(
                "GET {target} HTTP/1.1\r\nhost: 127.0.0.1\r\nupgrade: websocket\r\nconnection: Upgrade\r\n\
                 sec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\nsec-websocket-version: 13\r\n\
                 sec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
            )
        };
        let address = server.address();
        let answer = |request: String| async move {
            let mut c = TcpStream::connect(address).await.unwrap();
            c.write_all(request.as_bytes()).await.unwrap();
            let mut buf = vec![0u8; 4096];
            let n = tokio::time::timeout(Duration::from_secs(10), c.read(&mut buf))
                .await
                .expect("an answer within 10 s")
                .unwrap();
            String::from_utf8_lossy(&buf[..n]).into_owned()
        };
        let refused = answer(upgrade("/")).await;
        assert!(refused.starts_with("HTTP/1.1 401"), "{refused}");
        assert!(refused.contains("?token="), "{refused}");
        let admitted = answer(upgrade("/?token=s3cret-token-of-20%2B%26")).await;
        assert!(admitted.starts_with("HTTP/1.1 101"), "{admitted}");
        assert!(admitted.contains("foxglove.sdk.v1"), "{admitted}");
        server.stop().await;
    }
}
