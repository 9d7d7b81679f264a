//! `GET /api/auth`: the operator token checked without changing anything, against the real
//! binary.

use crate::util;

use util::*;

#[test]
fn the_token_is_checked_without_changing_anything() {
    let s = Server::start("mapaman");
    let before = s.get("/api/status");
    for wrong in [None, Some("not-the-token"), Some(""), Some("test-token ")] {
        let (code, body) = s.call_as("GET", "/api/auth", None, wrong);
        // A trailing space is trimmed as in any `Authorization` header: that one is good.
        if wrong == Some("test-token ") {
            assert_eq!(code, 200, "{body}");
            continue;
        }
        assert_error(code, &body, 401, "unauthorized");
    }
    let (code, body) = s.call_as("GET", "/api/auth", None, Some(TOKEN));
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["token_required"], true);
    let after = s.get("/api/status");
    assert_eq!(before["strategy"], after["strategy"]);
    assert_eq!(before["state"], after["state"]);

    // A server without a token: anyone is fine.
    let dir = tempfile::tempdir().unwrap();
    let open = Server::start_args("rrr3", &dir.path().join("t.sqlite"), &[]);
    let (code, body) = open.call_as("GET", "/api/auth", None, None);
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["token_required"], false);
}
