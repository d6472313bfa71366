//! Bearer tokens: made once (`heapscan serve token create`), shown once, stored only as their SHA-256.

use axum::http::{HeaderMap, StatusCode, header};
use heapscan_pipelines::store::Store;
use rand::RngCore;
use sha2::{Digest, Sha256};

use crate::{Error, Result};

/// The prefix of every token (so that a leaked one is recognisable in logs and scanners).
const PREFIX: &str = "hst_";

/// Random bytes in a token (256 bits).
const TOKEN_BYTES: usize = 32;

/// The hex SHA-256 of a token, as the database stores it.
pub fn token_hash(token: &str) -> String {
    hex(&Sha256::digest(token.as_bytes()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Makes a token, stores its hash with `label`, and returns the token (the only time it is seen).
///
/// # Errors
/// A database error.
pub async fn create_token(store: &Store, label: &str) -> Result<String> {
    let mut bytes = [0u8; TOKEN_BYTES];
    // The thread's generator is a CSPRNG seeded from the operating system: tokens must not be predictable.
    rand::rng().fill_bytes(&mut bytes);
    let token = format!("{PREFIX}{}", hex(&bytes));
    store.add_token(&token_hash(&token), label).await?;
    Ok(token)
}

/// Checks the request's `Authorization: Bearer …` against the stored tokens; returns the token's label.
///
/// # Errors
/// 401 without a known token; a database error.
pub async fn require_token(store: &Store, headers: &HeaderMap) -> Result<String> {
    let unauthorized = |m: &str| Error::request(StatusCode::UNAUTHORIZED, m);
    let value = headers
        .get(header::AUTHORIZATION)
        .ok_or_else(|| unauthorized("this needs a bearer token (Authorization: Bearer hst_…)"))?;
    let token = value
        .to_str()
        .ok()
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .filter(|t| t.starts_with(PREFIX))
        .ok_or_else(|| unauthorized("the Authorization header is not a heapscan bearer token"))?;
    store.token_label(&token_hash(token)).await?.ok_or_else(|| unauthorized("unknown token"))
}
