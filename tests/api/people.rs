//! Logging in and out, back-off after failures, and API tokens, on both backends.

use std::time::Duration;

use crate::common::{assert_problem, read_as, spawn_app, Backend};
use carina::domain::UserName;
use carina::services::accounts::{add_user, issue_token};
use serde_json::{json, Value};

crate::on_both_backends! {
    people_log_in_and_out,
    failed_log_ins_back_off,
    api_tokens_are_scoped_and_expire,
    people_and_tokens_are_managed_over_the_api
}

const PASSWORD: &str = "correct horse battery";

async fn people_log_in_and_out(backend: Backend) {
    let app = spawn_app(backend).await;
    // No credential of its own: each request here brings the one it is about.
    let plain = reqwest::Client::new();
    add_user(
        app.accounts.as_ref(),
        "dr.lee",
        PASSWORD,
        false,
        &UserName::anonymous(),
    )
    .await
    .unwrap();
    let login = |name: &'static str, password: &'static str| {
        plain
            .post(app.url("/api/v1/login"))
            .json(&json!({ "name": name, "password": password }))
            .send()
    };
    let wrong = assert_problem(
        login("dr.lee", "wrong password!").await.unwrap(),
        401,
        "login_failed",
    )
    .await;
    let unknown = assert_problem(
        login("dr.nobody", PASSWORD).await.unwrap(),
        401,
        "login_failed",
    )
    .await;
    assert_eq!(
        wrong.detail, unknown.detail,
        "a wrong name and a wrong password read the same"
    );

    let ok = login("dr.lee", PASSWORD).await.unwrap();
    assert_eq!(ok.status().as_u16(), 200);
    let cookie = ok.headers()["set-cookie"].to_str().unwrap().to_owned();
    for flag in ["HttpOnly", "SameSite=Strict", "Path=/", "Max-Age=43200"] {
        assert!(cookie.contains(flag), "{cookie}");
    }
    assert!(
        !cookie.contains("Secure"),
        "plain HTTP on loopback: {cookie}"
    );
    let session = cookie.split(';').next().unwrap().to_owned();
    let me: Value = ok.json().await.unwrap();
    let csrf = me["csrf_token"].as_str().unwrap().to_owned();
    assert_eq!(csrf.len(), 43);

    let who = |cookie: String| {
        plain
            .get(app.url("/api/v1/me"))
            .header("cookie", cookie)
            .send()
    };
    let me: Value = read_as(who(session.clone()).await.unwrap(), 200).await;
    assert_eq!(
        (me["name"].as_str(), me["via"].as_str()),
        (Some("dr.lee"), Some("session"))
    );
    assert_eq!(me["csrf_token"], csrf);
    assert_problem(
        plain.get(app.url("/api/v1/me")).send().await.unwrap(),
        401,
        "unauthenticated",
    )
    .await;
    assert_problem(
        who("carina_session=made-up".into()).await.unwrap(),
        401,
        "unauthenticated",
    )
    .await;

    // A change under the cookie needs the session's CSRF token: another site's page could send the cookie,
    // not the token.
    let create = |csrf: Option<&str>| {
        let name = format!("Logged-in study {}", csrf.map_or(0, str::len));
        let mut request = plain
            .post(app.url("/api/v1/projects"))
            .header("cookie", session.clone())
            .header("x-carina-user", "someone-else")
            .json(&json!({ "name": name }));
        if let Some(csrf) = csrf {
            request = request.header("x-csrf-token", csrf);
        }
        request.send()
    };
    let forged = assert_problem(create(None).await.unwrap(), 403, "csrf_failed").await;
    assert_eq!(forged.field.as_deref(), Some("x-csrf-token"));
    assert_problem(create(Some("guess")).await.unwrap(), 403, "csrf_failed").await;
    // Changes made under a log-in are the logged-in person's, whatever X-Carina-User claims.
    let made: Value = read_as(create(Some(&csrf)).await.unwrap(), 201).await;
    assert_eq!(made["created_by"], "dr.lee");
    // Reading needs no CSRF token; a cookie carina does not know is refused, not read as no one.
    let get_with = |cookie: &'static str, path: &'static str| {
        plain.get(app.url(path)).header("cookie", cookie).send()
    };
    let stale = get_with("carina_session=made-up", "/api/v1/projects")
        .await
        .unwrap();
    assert_problem(stale, 401, "unauthenticated").await;
    let page = get_with("carina_session=made-up", "/").await.unwrap();
    assert_eq!(
        page.status().as_u16(),
        200,
        "pages open whatever cookie is left"
    );
    let listed = plain
        .get(app.url("/api/v1/projects"))
        .header("cookie", session.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(listed.status().as_u16(), 200);

    let out = plain
        .post(app.url("/api/v1/logout"))
        .header("cookie", session.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(out.status().as_u16(), 204);
    assert!(out.headers()["set-cookie"]
        .to_str()
        .unwrap()
        .contains("Max-Age=0"));
    assert_problem(who(session).await.unwrap(), 401, "unauthenticated").await;
}

async fn failed_log_ins_back_off(backend: Backend) {
    let app = spawn_app(backend).await;
    // No credential of its own: each request here brings the one it is about.
    let plain = reqwest::Client::new();
    add_user(
        app.accounts.as_ref(),
        "guessed",
        PASSWORD,
        false,
        &UserName::anonymous(),
    )
    .await
    .unwrap();
    let login = |password: &'static str| {
        plain
            .post(app.url("/api/v1/login"))
            .json(&json!({ "name": "guessed", "password": password }))
            .send()
    };
    for _ in 0..5 {
        assert_problem(
            login("not the password").await.unwrap(),
            401,
            "login_failed",
        )
        .await;
    }
    // The fifth failure starts a wait: even the right password is not checked until it passes.
    let locked = login(PASSWORD).await.unwrap();
    let retry: u64 = locked.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((25..=30).contains(&retry), "{retry}");
    assert_problem(locked, 429, "too_many_attempts").await;
    // Another person is not held up by it.
    add_user(
        app.accounts.as_ref(),
        "other",
        PASSWORD,
        false,
        &UserName::anonymous(),
    )
    .await
    .unwrap();
    let other = plain
        .post(app.url("/api/v1/login"))
        .json(&json!({ "name": "other", "password": PASSWORD }))
        .send()
        .await
        .unwrap();
    assert_eq!(other.status().as_u16(), 200);
}

async fn api_tokens_are_scoped_and_expire(backend: Backend) {
    let app = spawn_app(backend).await;
    // No credential of its own: each request here brings the one it is about.
    let plain = reqwest::Client::new();
    add_user(
        app.accounts.as_ref(),
        "script-owner",
        PASSWORD,
        false,
        &UserName::anonymous(),
    )
    .await
    .unwrap();
    let now = chrono::Utc::now().timestamp_millis();
    let (secret, token) = issue_token(
        app.accounts.as_ref(),
        "script-owner",
        "nightly export",
        false,
        None,
        now + 86_400_000,
    )
    .await
    .unwrap();
    assert!(secret.starts_with("carina_"));
    let me = |secret: String| plain.get(app.url("/api/v1/me")).bearer_auth(secret).send();
    let seen: Value = read_as(me(secret.clone()).await.unwrap(), 200).await;
    assert_eq!(seen["via"], "token");
    assert_eq!(seen["token_name"], "nightly export");
    assert_eq!(seen["can_write"], false);
    assert!(seen["csrf_token"].is_null());
    let again = issue_token(
        app.accounts.as_ref(),
        "script-owner",
        "nightly export",
        true,
        None,
        now + 1000,
    )
    .await;
    assert!(again.is_err(), "token names are unique per user");

    // A read-only token reads and changes nothing; a write token changes, as its user.
    let post = |secret: String| {
        plain
            .post(app.url("/api/v1/projects"))
            .bearer_auth(secret)
            .json(&json!({ "name": "Scripted" }))
            .send()
    };
    let read = plain
        .get(app.url("/api/v1/projects"))
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    assert_eq!(read.status().as_u16(), 200);
    assert_problem(post(secret.clone()).await.unwrap(), 403, "read_only_token").await;
    let (writer, _) = issue_token(
        app.accounts.as_ref(),
        "script-owner",
        "import",
        true,
        None,
        now + 86_400_000,
    )
    .await
    .unwrap();
    let made: Value = read_as(post(writer).await.unwrap(), 201).await;
    assert_eq!(made["created_by"], "script-owner");

    app.accounts
        .revoke_api_token(token.user_id, token.id)
        .await
        .unwrap();
    assert_problem(me(secret.clone()).await.unwrap(), 401, "unauthenticated").await;
    let revoked = plain
        .get(app.url("/api/v1/projects"))
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    assert_problem(revoked, 401, "unauthenticated").await;

    let (short, _) = issue_token(
        app.accounts.as_ref(),
        "script-owner",
        "short",
        true,
        None,
        now + 300,
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_problem(me(short).await.unwrap(), 401, "unauthenticated").await;
    assert_problem(
        me("carina_guess".into()).await.unwrap(),
        401,
        "unauthenticated",
    )
    .await;
}

async fn people_and_tokens_are_managed_over_the_api(backend: Backend) {
    let app = spawn_app(backend).await;
    let plain = reqwest::Client::new();
    // An administrator adds a person; the person logs in with the password given.
    let added: Value = app
        .post_as(
            "/api/v1/users",
            json!({ "name": "dr.park", "password": PASSWORD }),
            201,
        )
        .await;
    assert_eq!(
        (added["is_admin"].as_bool(), added["created_by"].as_str()),
        (Some(false), Some("tester"))
    );
    let short = app
        .post_json(
            "/api/v1/users",
            json!({ "name": "dr.short", "password": "short" }),
        )
        .await;
    assert_eq!(
        assert_problem(short, 422, "invalid_field")
            .await
            .field
            .as_deref(),
        Some("password")
    );
    let again = app
        .post_json(
            "/api/v1/users",
            json!({ "name": "dr.park", "password": PASSWORD }),
        )
        .await;
    assert_problem(again, 409, "conflict").await;
    let login = |password: &'static str| {
        plain
            .post(app.url("/api/v1/login"))
            .json(&json!({ "name": "dr.park", "password": password }))
            .send()
    };
    let started = login(PASSWORD).await.unwrap();
    assert_eq!(started.status(), 200);
    let cookie = started.headers()["set-cookie"]
        .to_str()
        .unwrap()
        .split(';')
        .next()
        .unwrap()
        .to_owned();
    let me = |cookie: String| {
        plain
            .get(app.url("/api/v1/me"))
            .header("cookie", cookie)
            .send()
    };
    assert_eq!(me(cookie.clone()).await.unwrap().status(), 200);

    // A new password ends the sessions opened with the old one.
    let id = added["id"].as_str().unwrap();
    let patched = app
        .client
        .patch(app.url(&format!("/api/v1/users/{id}")))
        .json(&json!({ "password": "an entirely new one" }))
        .send()
        .await
        .unwrap();
    assert_eq!(patched.status(), 200);
    assert_problem(me(cookie).await.unwrap(), 401, "unauthenticated").await;
    assert_problem(login(PASSWORD).await.unwrap(), 401, "login_failed").await;

    // Their own tokens: issued over the API with the secret once, listed without it, revoked.
    let park_client = crate::common::client_with_token(
        &crate::common::bearer_for(app.accounts.as_ref(), "dr.park", false, true, None).await,
    );
    let issued: Value = read_as(
        park_client
            .post(app.url("/api/v1/me/tokens"))
            .json(&json!({ "name": "export", "days": 7 }))
            .send()
            .await
            .unwrap(),
        201,
    )
    .await;
    let secret = issued["secret"].as_str().unwrap().to_owned();
    assert!(secret.starts_with("carina_"));
    assert_eq!(issued["token"]["can_write"], false);
    let listed: Vec<Value> = read_as(
        park_client
            .get(app.url("/api/v1/me/tokens"))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert!(listed.iter().any(|t| t["name"] == "export"));
    assert!(
        !serde_json::to_string(&listed).unwrap().contains(&secret),
        "a secret is shown once"
    );
    let scripted = plain
        .get(app.url("/api/v1/me"))
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    let seen: Value = read_as(scripted, 200).await;
    assert_eq!(
        (seen["name"].as_str(), seen["token_name"].as_str()),
        (Some("dr.park"), Some("export"))
    );
    let too_long = park_client
        .post(app.url("/api/v1/me/tokens"))
        .json(&json!({ "name": "forever", "days": 5000 }))
        .send()
        .await
        .unwrap();
    assert_eq!(
        assert_problem(too_long, 422, "invalid_field")
            .await
            .field
            .as_deref(),
        Some("days")
    );
    let token_id = issued["token"]["id"].as_str().unwrap();
    let revoked = park_client
        .delete(app.url(&format!("/api/v1/me/tokens/{token_id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(revoked.status(), 204);
    let after = plain
        .get(app.url("/api/v1/me"))
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    assert_problem(after, 401, "unauthenticated").await;

    // Administrators come and go, but one stays.
    let users: Vec<Value> = app.get_as("/api/v1/users").await;
    let tester = users.iter().find(|u| u["name"] == "tester").unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let alone = app
        .client
        .patch(app.url(&format!("/api/v1/users/{tester}")))
        .json(&json!({ "is_admin": false }))
        .send()
        .await
        .unwrap();
    assert_problem(alone, 409, "conflict").await;
    let promoted: Value = read_as(
        app.client
            .patch(app.url(&format!("/api/v1/users/{id}")))
            .json(&json!({ "is_admin": true }))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(promoted["is_admin"], true);

    // Changes to people's accounts are in the server-wide audit log, with who made them, never a password.
    let log: Value = app.get_as("/api/v1/audit?limit=500").await;
    let park: Vec<&Value> = log["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["entity"] == "user" && e["entity_id"] == id)
        .collect();
    let actions: Vec<(&str, &str)> = park
        .iter()
        .map(|e| (e["action"].as_str().unwrap(), e["actor"].as_str().unwrap()))
        .collect();
    assert_eq!(
        actions,
        [
            ("update", "tester"),
            ("update", "tester"),
            ("create", "tester")
        ]
    );
    assert_eq!(park[1]["after"]["password_changed"], true);
    assert_eq!(park[0]["after"]["is_admin"], true);
    let text = log.to_string();
    assert!(
        !text.contains("argon2") && !text.contains("an entirely new one"),
        "{text}"
    );
    let refused = app
        .client_as("dr.nobody", false, None)
        .await
        .get(app.url("/api/v1/audit"))
        .send()
        .await
        .unwrap();
    assert_problem(refused, 403, "forbidden").await;
}

/// `carina user add` makes up a password and prints it once; `carina token add` prints the token once; both
/// name what is wrong.
#[test]
fn people_and_tokens_are_added_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let mut all: Vec<&std::ffi::OsStr> = vec!["--data-dir".as_ref(), dir.path().as_os_str()];
        all.extend(args.iter().map(|a| std::ffi::OsStr::new(*a)));
        crate::common::run_carina(&all)
    };
    let (code, out, err) = run(&["user", "add", "dr.lee", "--admin"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("added user dr.lee (admin)"), "{out}");
    let password = out
        .lines()
        .find_map(|l| l.strip_prefix("password: "))
        .expect("the made-up password is printed");
    assert_eq!(password.len(), 43);
    let (code, _, err) = run(&["user", "add", "dr.lee"]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"), "{err}");
    let (code, out, err) = run(&["token", "add", "dr.lee", "export", "--write", "--days", "7"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("read and write"), "{out}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("carina_") && l.len() == 50),
        "{out}"
    );
    let (code, _, err) = run(&["token", "add", "nobody", "export"]);
    assert_ne!(code, 0);
    assert!(err.contains("user nobody does not exist"), "{err}");
}
