//! Service names under a configurable prefix.
//!
//! Every service of one daemon lives under one prefix (`stiction` by default), so that
//! several daemons — several robots, or tests running in parallel — share a machine without
//! seeing each other's frames.

/// Why a prefix cannot name services.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// The prefix is empty.
    #[error("the prefix is empty")]
    Empty,
    /// The prefix is longer than [`ServiceNames::MAX_PREFIX_LEN`].
    #[error("the prefix is {0} characters long; at most {max} are allowed", max = ServiceNames::MAX_PREFIX_LEN)]
    TooLong(usize),
    /// The prefix holds a character other than ASCII letters, digits, `_`, `-`, `.` and `/`,
    /// or starts or ends with `/`.
    #[error("the prefix '{0}' may hold only ASCII letters, digits, '_', '-', '.' and inner '/'")]
    BadCharacter(String),
}

/// The names of one daemon's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// The prefix used when neither the config nor the command line names one.
    pub const DEFAULT_PREFIX: &'static str = "stiction";
    /// The longest prefix accepted; iceoryx2 service names hold up to 255 bytes.
    pub const MAX_PREFIX_LEN: usize = 200;

    /// Names under `prefix`.
    pub fn new(prefix: &str) -> Result<Self, NameError> {
        if prefix.is_empty() {
            return Err(NameError::Empty);
        }
        if prefix.len() > Self::MAX_PREFIX_LEN {
            return Err(NameError::TooLong(prefix.len()));
        }
        let allowed = |c: char| c.is_ascii_alphanumeric() || "_-./".contains(c);
        if !prefix.chars().all(allowed) || prefix.starts_with('/') || prefix.ends_with('/') {
            return Err(NameError::BadCharacter(prefix.to_owned()));
        }
        Ok(Self {
            prefix: prefix.to_owned(),
        })
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Depth frames (publish-subscribe, `[u16]` with a [`crate::FrameHeader`]), and the event
    /// that wakes the daemon for each (same name, event pattern).
    pub fn frames(&self) -> String {
        format!("{}/frames", self.prefix)
    }

    /// Queries (request-response) and the event that wakes the daemon for each request.
    pub fn query(&self) -> String {
        format!("{}/query", self.prefix)
    }

    /// The event the daemon fires after sending responses, which wakes waiting clients.
    pub fn query_responses(&self) -> String {
        format!("{}/query/responses", self.prefix)
    }

    /// The event fired on every model change.
    pub fn model_updated(&self) -> String {
        format!("{}/model/updated", self.prefix)
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self {
            prefix: Self::DEFAULT_PREFIX.to_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_prefix() {
        let n = ServiceNames::new("robot-7/test.1").unwrap();
        assert_eq!(n.frames(), "robot-7/test.1/frames");
        assert_eq!(n.query(), "robot-7/test.1/query");
        assert_eq!(ServiceNames::default().prefix(), "stiction");
    }

    #[test]
    fn bad_prefixes_are_refused() {
        assert_eq!(ServiceNames::new(""), Err(NameError::Empty));
        assert!(matches!(
            ServiceNames::new("a b"),
            Err(NameError::BadCharacter(_))
        ));
        assert!(matches!(
            ServiceNames::new("/abs"),
            Err(NameError::BadCharacter(_))
        ));
        assert!(matches!(
            ServiceNames::new(&"x".repeat(201)),
            Err(NameError::TooLong(201))
        ));
    }
}
