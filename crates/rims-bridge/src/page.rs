//! The operator page: `GET /` is one self-contained HTML page (`page.html`, no external
//! resource), `GET /ws` its WebSocket. The bridge pushes the daemon's JSON lines to every
//! page; a page sends control frames (`{"cmd":"mark","id":12,"token":"…","req":1}`), each
//! checked against the token here before anything reaches the daemon.
//!
//! Bad clients stay contained: a connection that sends no request head within
//! [`HEAD_TIMEOUT`] is closed, request heads and WebSocket messages are bounded, a page that
//! does not read is dropped once its writes time out ([`SEND_TIMEOUT`]) or it falls
//! [`PAGE_BACKLOG`] lines behind, and at most `[bridge] max_clients` are served at once.

use crate::daemon;
use crate::token;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::protocol::{Role, WebSocketConfig};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::WebSocketStream;

/// The page.
pub const PAGE_HTML: &str = include_str!("page.html");
/// Longest request head, bytes.
pub const MAX_HEAD_BYTES: usize = 8 * 1024;
/// Longest WebSocket message from a page, bytes.
pub const MAX_FRAME_BYTES: usize = 4 * 1024;
/// A connection must send its request head within this time.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// A write to a page that takes longer drops the page.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(5);
/// Lines a page may fall behind before it is dropped.
pub const PAGE_BACKLOG: usize = 512;
/// Connections that may be sending their request head at once (idle connections wait here
/// for [`HEAD_TIMEOUT`], apart from the pages being served).
pub const MAX_PENDING: usize = 512;

/// What the daemon link publishes to the pages.
pub struct Hub {
    tx: broadcast::Sender<Arc<str>>,
    /// The latest line of each topic a new page starts from (`hello`, `link`, `status`,
    /// `pose`, `rate`, `run`, `mark`).
    latest: Mutex<BTreeMap<String, Arc<str>>>,
}

impl Hub {
    /// An empty hub.
    pub fn new() -> Hub {
        Hub {
            tx: broadcast::channel(PAGE_BACKLOG).0,
            latest: Mutex::default(),
        }
    }

    /// Publish a daemon line of `topic` to every page.
    pub fn publish(&self, topic: &str, line: &str) {
        let line: Arc<str> = Arc::from(line);
        if matches!(
            topic,
            "status" | "pose" | "rate" | "run" | "mark" | "hello" | "link"
        ) {
            self.latest
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(topic.to_string(), Arc::clone(&line));
        }
        let _ = self.tx.send(line);
    }

    /// The daemon's `hello` (protocol, course).
    pub fn set_hello(&self, hello: &Value) {
        self.publish(
            "hello",
            &json!({"topic": "hello", "daemon": hello}).to_string(),
        );
    }

    /// The daemon link went up or down.
    pub fn set_link(&self, up: bool) {
        self.publish(
            "link",
            &json!({"topic": "link", "connected": up}).to_string(),
        );
    }

    fn snapshot(&self) -> Vec<Arc<str>> {
        let latest = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        // hello first: the page draws the course before the first pose
        let mut v: Vec<Arc<str>> = latest.get("hello").cloned().into_iter().collect();
        v.extend(
            latest
                .iter()
                .filter(|(k, _)| *k != "hello")
                .map(|(_, l)| Arc::clone(l)),
        );
        v
    }
}

impl Default for Hub {
    fn default() -> Self {
        Self::new()
    }
}

/// What control frames need.
pub struct Control {
    /// The token.
    pub token: String,
    /// The daemon's control socket.
    pub socket: PathBuf,
}

/// Serve pages on `listener` until an accept fails for good.
pub async fn serve(
    listener: TcpListener,
    hub: Arc<Hub>,
    control: Arc<Control>,
    max_clients: usize,
) -> anyhow::Result<()> {
    let active = Arc::new(AtomicUsize::new(0));
    let pending = Arc::new(AtomicUsize::new(0));
    loop {
        let (sock, addr) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                // EMFILE and the like: wait instead of spinning
                tracing::warn!("page server: accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        if pending.load(Ordering::Relaxed) >= MAX_PENDING {
            drop(sock);
            continue;
        }
        pending.fetch_add(1, Ordering::Relaxed);
        let (hub, control) = (Arc::clone(&hub), Arc::clone(&control));
        let slots = Slots {
            active: Arc::clone(&active),
            pending: Arc::clone(&pending),
            max_clients,
        };
        tokio::spawn(async move {
            if let Err(e) = connection(sock, &hub, &control, slots).await {
                tracing::debug!("page client {addr}: {e}");
            }
        });
    }
}

/// The connection's share of the limits: it holds a pending slot until its head is read,
/// then (a WebSocket) one of the `max_clients` slots.
struct Slots {
    active: Arc<AtomicUsize>,
    pending: Arc<AtomicUsize>,
    max_clients: usize,
}

/// Releases a counter slot when dropped.
struct Held(Arc<AtomicUsize>);

impl Drop for Held {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

fn http_response(status: &str, content_type: &str, body: &[u8]) -> Vec<u8> {
    let mut r = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\n\
         Content-Security-Policy: default-src 'self'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; connect-src 'self'\r\n\
         Connection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    r.extend_from_slice(body);
    r
}

/// Read the request head (up to the blank line); `(head length, bytes read)`.
async fn read_head(sock: &mut TcpStream) -> anyhow::Result<(usize, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = sock.read(&mut chunk).await?;
        if n == 0 {
            anyhow::bail!("closed before the request head");
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            return Ok((i + 4, buf));
        }
        if buf.len() > MAX_HEAD_BYTES {
            anyhow::bail!("request head over {MAX_HEAD_BYTES} bytes");
        }
    }
}

async fn connection(
    mut sock: TcpStream,
    hub: &Hub,
    control: &Control,
    slots: Slots,
) -> anyhow::Result<()> {
    let head = {
        let _pending = Held(Arc::clone(&slots.pending));
        tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut sock)).await
    };
    let (head_len, buf) = match head {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("no request head within {HEAD_TIMEOUT:?}"),
    };
    let mut headers = [httparse::EMPTY_HEADER; 32];
    let mut req = httparse::Request::new(&mut headers);
    if !matches!(
        req.parse(&buf[..head_len]),
        Ok(httparse::Status::Complete(_))
    ) {
        sock.write_all(&http_response(
            "400 Bad Request",
            "text/plain",
            b"bad request\n",
        ))
        .await?;
        return Ok(());
    }
    let header = |name: &str| {
        req.headers
            .iter()
            .find(|h| h.name.eq_ignore_ascii_case(name))
            .and_then(|h| std::str::from_utf8(h.value).ok())
    };
    let path = req.path.unwrap_or("/").split('?').next().unwrap_or("/");
    let upgrade = header("upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    match (req.method, path, upgrade) {
        (Some("GET"), "/ws", true) => {
            let Some(key) = header("sec-websocket-key") else {
                sock.write_all(&http_response("400 Bad Request", "text/plain", b"no key\n"))
                    .await?;
                return Ok(());
            };
            if slots.active.fetch_add(1, Ordering::Relaxed) >= slots.max_clients {
                slots.active.fetch_sub(1, Ordering::Relaxed);
                let body = format!("busy: {} pages connected\n", slots.max_clients);
                sock.write_all(&http_response(
                    "503 Service Unavailable",
                    "text/plain",
                    body.as_bytes(),
                ))
                .await?;
                return Ok(());
            }
            let _active = Held(Arc::clone(&slots.active));
            let accept =
                tokio_tungstenite::tungstenite::handshake::derive_accept_key(key.as_bytes());
            sock.write_all(
                format!(
                    "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\
                     Connection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
                )
                .as_bytes(),
            )
            .await?;
            let config = WebSocketConfig::default()
                .max_message_size(Some(MAX_FRAME_BYTES))
                .max_frame_size(Some(MAX_FRAME_BYTES));
            let ws = WebSocketStream::from_partially_read(
                sock,
                buf[head_len..].to_vec(),
                Role::Server,
                Some(config),
            )
            .await;
            page_socket(ws, hub, control).await
        }
        (Some("GET"), "/" | "/index.html", _) => {
            sock.write_all(&http_response(
                "200 OK",
                "text/html; charset=utf-8",
                PAGE_HTML.as_bytes(),
            ))
            .await?;
            Ok(())
        }
        (Some("GET"), _, _) => {
            sock.write_all(&http_response(
                "404 Not Found",
                "text/plain",
                b"not found\n",
            ))
            .await?;
            Ok(())
        }
        _ => {
            sock.write_all(&http_response(
                "405 Method Not Allowed",
                "text/plain",
                b"GET only\n",
            ))
            .await?;
            Ok(())
        }
    }
}

async fn send(
    sink: &mut (impl SinkExt<Message, Error = tokio_tungstenite::tungstenite::Error> + Unpin),
    text: &str,
) -> anyhow::Result<()> {
    match tokio::time::timeout(SEND_TIMEOUT, sink.send(Message::text(text))).await {
        Ok(r) => Ok(r?),
        Err(_) => anyhow::bail!("the page does not read (write timed out)"),
    }
}

async fn page_socket(
    ws: WebSocketStream<TcpStream>,
    hub: &Hub,
    control: &Control,
) -> anyhow::Result<()> {
    let (mut sink, mut stream) = ws.split();
    let mut rx = hub.tx.subscribe();
    for line in hub.snapshot() {
        send(&mut sink, &line).await?;
    }
    loop {
        tokio::select! {
            line = rx.recv() => match line {
                Ok(line) => send(&mut sink, &line).await?,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    let _ = send(&mut sink, &json!({
                        "topic": "dropped",
                        "reason": format!("this page fell {n} lines behind; reload")
                    }).to_string()).await;
                    anyhow::bail!("lagged {n} lines");
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
            frame = stream.next() => match frame {
                Some(Ok(Message::Text(t))) => {
                    let reply = control_frame(control, t.as_str()).await;
                    send(&mut sink, &reply.to_string()).await?;
                }
                Some(Ok(Message::Binary(_))) => {
                    let reply = json!({"topic": "reply", "ok": false,
                        "error": "binary frames are not understood; send JSON text"});
                    send(&mut sink, &reply.to_string()).await?;
                }
                Some(Ok(Message::Close(_))) | None => return Ok(()),
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    // over-long or malformed frames end here: the page is closed
                    let _ = sink.send(Message::Close(None)).await;
                    anyhow::bail!("{e}");
                }
            },
        }
    }
}

/// Check and forward one control frame; the reply for the page.
pub async fn control_frame(control: &Control, text: &str) -> Value {
    let v: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return reply(&Value::Null, false, &format!("not JSON: {e}")),
    };
    let req = v.get("req").cloned().unwrap_or(Value::Null);
    let Some(cmd) = v.get("cmd").and_then(Value::as_str) else {
        return reply(&req, false, "a control frame needs a string \"cmd\"");
    };
    let request = match cmd {
        "mark" => match v
            .get("id")
            .and_then(Value::as_u64)
            .and_then(|i| u32::try_from(i).ok())
        {
            Some(id) => json!({"cmd": "mark", "id": id}),
            None => return reply(&req, false, "mark needs an \"id\" 0..=4294967295"),
        },
        "run" => match v.get("action").and_then(Value::as_str) {
            Some(a @ ("start" | "stop" | "split")) => json!({"cmd": "run", "action": a}),
            _ => return reply(&req, false, "run needs an \"action\": start, stop or split"),
        },
        "note" => match v.get("text").and_then(Value::as_str) {
            Some(t) => json!({"cmd": "note", "text": t}),
            None => return reply(&req, false, "note needs a string \"text\""),
        },
        other => {
            return reply(
                &req,
                false,
                &format!("unknown control {other:?} (known: mark, run, note)"),
            )
        }
    };
    let authorised = v
        .get("token")
        .and_then(Value::as_str)
        .is_some_and(|t| token::matches(&control.token, t));
    if !authorised {
        return reply(
            &req,
            false,
            "refused: this control needs the operator token (bridge.token_file)",
        );
    }
    let socket = control.socket.clone();
    let answer = tokio::task::spawn_blocking(move || daemon::command(&socket, &request))
        .await
        .unwrap_or_else(|e| json!({"ok": false, "error": format!("bridge: {e}")}));
    json!({"topic": "reply", "req": req, "cmd": cmd, "ok": answer["ok"] == true, "daemon": answer})
}

fn reply(req: &Value, ok: bool, error: &str) -> Value {
    json!({"topic": "reply", "req": req, "ok": ok, "error": error})
}
