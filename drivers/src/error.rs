//! The one error type every driver reading and command returns.

/// Why a driver could not deliver a reading or accept a command.
///
/// Non-finite values are never handed out as data: a driver that receives a
/// NaN or infinite value from its device returns [`DriverError::NonFinite`], so a
/// consumer cannot use a NaN by accident; the engine turns it into a guard
/// violation like a silent driver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// The device produced nothing new for longer than its freshness bound.
    #[error("{device}: no new data since t = {last_s:.3} s{}", ago(.silent_for_s))]
    Silent { device: &'static str, last_s: f64, silent_for_s: f64 },
    /// The device delivered a NaN or infinite value.
    #[error("{device}: {what} is not a finite number")]
    NonFinite { device: &'static str, what: &'static str },
    /// A command would move past a joint, speed or workspace limit.
    #[error("{device}: {detail}")]
    LimitViolation { device: &'static str, joint: Option<usize>, detail: String },
    /// A Cartesian target the arm cannot reach.
    #[error("{device}: target unreachable: {detail}")]
    Unreachable { device: &'static str, detail: String },
    /// A malformed command (wrong length, non-finite values).
    #[error("{device}: invalid command: {detail}")]
    InvalidCommand { device: &'static str, detail: String },
    /// A driver process keeps sending messages that break the protocol (another
    /// version, impossible sizes, NaN in a pose, values beyond any sensor's
    /// range): `rejected` of its recent messages.
    #[error("{device}: malformed messages ({rejected} recently), the last: {reason}")]
    Garbled { device: &'static str, rejected: u32, reason: String },
    /// The device does not offer this reading or mode.
    #[error("{device}: {what} is not available")]
    NotAvailable { device: &'static str, what: &'static str },
}

/// How long ago a silent device's last reading was, for its message: a
/// device that stops answering commands may still hold a reading younger
/// than a millisecond, which "0.000 s ago" would only confuse.
fn ago(silent_for_s: &f64) -> String {
    if *silent_for_s >= 0.5e-3 { format!(", {silent_for_s:.3} s ago") } else { String::new() }
}

/// `Err(NonFinite)` unless every value is finite.
pub fn check_finite<'a>(
    device: &'static str,
    what: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<(), DriverError> {
    if values.into_iter().all(|v| v.is_finite()) { Ok(()) } else { Err(DriverError::NonFinite { device, what }) }
}
