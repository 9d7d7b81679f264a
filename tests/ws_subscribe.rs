//! `/ws` subscriptions against the real binary: a client that subscribes gets only its
//! channels at its rate; bad, huge and too many messages are refused and change nothing.

use crate::util;

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;
use util::*;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The next JSON frame (pings skipped), within 5 s.
async fn frame(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a frame within 5 s")
            .expect("the socket is open")
            .expect("a message");
        if let Message::Text(t) = m {
            return serde_json::from_str(&t).expect("JSON");
        }
    }
}

/// The next frame of type `kind`.
async fn next_of(ws: &mut Ws, kind: &str) -> Value {
    for _ in 0..500 {
        let f = frame(ws).await;
        if f["type"] == kind {
            return f;
        }
        assert!(f["type"] != "error", "{f} while waiting for `{kind}`");
    }
    panic!("no `{kind}` frame in 500")
}

async fn connect(s: &Server) -> Ws {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", s.addr))
        .await
        .unwrap();
    assert_eq!(frame(&mut ws).await["type"], "hello");
    ws
}

async fn say(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

fn names(f: &Value) -> Vec<String> {
    let mut n: Vec<String> = f["channels"].as_object().unwrap().keys().cloned().collect();
    n.sort();
    n
}

const THREE: [&str; 3] = ["roll_d_deg", "roll_fb_deg", "u1_v"];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_channels_at_50_samples_a_second() {
    let s = Server::start("mapaman");
    let (code, body) = tokio::task::block_in_place(|| {
        s.call("POST", "/api/run", Some(json!({"trajectory": "bicycle8"})))
    });
    assert_eq!(code, 202, "{body}");
    let mut ws = connect(&s).await;
    let full = next_of(&mut ws, "telemetry").await;
    assert!(names(&full).len() > 20, "the full stream first");
    say(
        &mut ws,
        json!({"type": "subscribe", "channels": THREE, "max_rate_hz": 50}),
    )
    .await;
    let ok = next_of(&mut ws, "subscribed").await;
    assert_eq!(ok["rate_hz"], 50.0);
    let listed: Vec<&str> = ok["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(listed, THREE);
    // Every following batch: those three only; count samples over 3 s of rig time.
    let (mut first, mut last, mut samples) = (None::<f64>, 0.0, 0usize);
    let mut seqs = Vec::new();
    while first.is_none_or(|f| last - f < 3.0) {
        let f = next_of(&mut ws, "telemetry").await;
        assert_eq!(names(&f), THREE.map(String::from).to_vec(), "{f}");
        let t: Vec<f64> = f["t_s"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for c in THREE {
            assert_eq!(f["channels"][c].as_array().unwrap().len(), t.len());
        }
        // Rows come in pairs, the first and last sample of a bucket of 40 (39 ms apart, more
        // over missed periods).
        assert_eq!(t.len() % 2, 0);
        for pair in t.chunks(2) {
            assert!(pair[1] - pair[0] >= 0.0389, "{t:?}");
        }
        seqs.push(f["seq"].as_u64().unwrap());
        if first.is_none() {
            // The first batch of a subscription may start mid-bucket; measure from its end.
            first = t.last().copied();
            last = first.unwrap();
            continue;
        }
        samples += t.len();
        last = *t.last().unwrap();
    }
    // At most 50/s; fewer only by the periods this busy machine made the loop miss (rig
    // time moves on over them, with no sample).
    let rate = samples as f64 / (last - first.unwrap());
    assert!(
        (40.0..=50.5).contains(&rate),
        "{samples} samples in {} s of run time: {rate}/s",
        last - first.unwrap()
    );
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "{seqs:?}");
    }
    // Back to everything: a subscribe without channels at the control rate is the full
    // stream.
    say(&mut ws, json!({"type": "subscribe"})).await;
    assert_eq!(next_of(&mut ws, "subscribed").await["rate_hz"], 1000.0);
    let f = next_of(&mut ws, "telemetry").await;
    assert_eq!(names(&f).len(), names(&full).len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_subscriptions_are_refused_and_change_nothing() {
    let s = Server::start("mapaman");
    let mut ws = connect(&s).await;
    say(
        &mut ws,
        json!({"type": "subscribe", "channels": THREE, "max_rate_hz": 20}),
    )
    .await;
    next_of(&mut ws, "subscribed").await;
    let bad = [
        (
            json!({"type": "subscribe", "channels": ["roll_d_deg", "x_tab_mm"]}),
            "unknown_channel",
        ),
        (json!({"type": "subscribe", "channels": []}), "bad_channels"),
        (json!({"type": "subscribe", "max_rate_hz": -3}), "bad_rate"),
        (json!({"type": "subscribe", "max_rate_hz": 0}), "bad_rate"),
        (
            json!({"type": "subscribe", "max_rate_hz": 1e300}),
            "bad_rate",
        ),
        (
            json!({"type": "subscribe", "max_rate_hz": "fast"}),
            "bad_message",
        ),
        (json!({"type": "unsubscribe"}), "bad_message"),
        (json!(["subscribe"]), "bad_message"),
    ];
    for (m, code) in &bad {
        say(&mut ws, m.clone()).await;
        let e = next_of(&mut ws, "error").await;
        assert_eq!(e["code"], *code, "{m}: {e}");
        assert!(!e["message"].as_str().unwrap().is_empty());
    }
    // Not JSON, NaN, a binary message.
    for raw in [
        "{\"type\":\"subscribe\",\"max_rate_hz\":NaN}",
        "subscribe me",
    ] {
        ws.send(Message::Text(raw.into())).await.unwrap();
        assert_eq!(next_of(&mut ws, "error").await["code"], "bad_message");
    }
    ws.send(Message::Binary(vec![1, 2, 3].into()))
        .await
        .unwrap();
    assert_eq!(next_of(&mut ws, "error").await["code"], "bad_message");
    // The unknown channel is named.
    say(&mut ws, bad[0].0.clone()).await;
    let e = next_of(&mut ws, "error").await;
    assert!(e["message"].as_str().unwrap().contains("x_tab_mm"), "{e}");
    // Nothing changed: still the three channels at 20/s.
    let f = next_of(&mut ws, "telemetry").await;
    assert_eq!(names(&f), THREE.map(String::from).to_vec());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_and_too_many_messages_close_the_socket() {
    let s = Server::start("rrr3");
    // A message over 4 KiB: the socket is closed.
    let mut ws = connect(&s).await;
    let huge = json!({"type": "subscribe", "channels": vec!["x_d_mm"; 2000]});
    let _ = ws.send(Message::Text(huge.to_string().into())).await;
    let closed = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match ws.next().await {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return true,
                Some(Ok(_)) => {}
            }
        }
    })
    .await;
    assert_eq!(closed, Ok(true), "a huge message closes the socket");
    // Forty messages at once: the burst is 16, then a close with the reason.
    let mut ws = connect(&s).await;
    for _ in 0..40 {
        if ws
            .send(Message::Text(
                r#"{"type":"subscribe","max_rate_hz":10}"#.into(),
            ))
            .await
            .is_err()
        {
            break;
        }
    }
    let reason = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match ws.next().await {
                Some(Ok(Message::Close(Some(c)))) => return Some((c.code, c.reason.to_string())),
                None | Some(Err(_)) | Some(Ok(Message::Close(None))) => return None,
                Some(Ok(_)) => {}
            }
        }
    })
    .await
    .expect("closed within 5 s");
    let (code, why) = reason.expect("a close frame with a reason");
    assert_eq!(u16::from(code), 1008);
    assert!(why.contains("messages a second"), "{why}");
    // The server is fine: a new client gets its hello.
    connect(&s).await;
}
