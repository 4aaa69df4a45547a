//! Blocking queries to a running daemon.

use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use stiction_shared::query::{BestReport, ExtractionReport, ObjectReport, decode_body};
use stiction_shared::services::{self, Access, ServiceError};
use stiction_shared::{
    ErrorBody, PROTOCOL_VERSION, QueryKind, QueryRequest, ResponseHeader, ResponseStatus,
    ServiceNames, StatusReport,
};

/// Why a query failed.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// No daemon serves this prefix.
    #[error("no stictiond is running at prefix '{prefix}'")]
    NoDaemon {
        /// The prefix asked.
        prefix: String,
    },
    /// The daemon did not answer in time.
    #[error("stictiond at prefix '{prefix}' did not answer within {} ms", timeout.as_millis())]
    Timeout {
        /// The prefix asked.
        prefix: String,
        /// How long the client waited.
        timeout: Duration,
    },
    /// Client and daemon speak different protocol versions.
    #[error(
        "protocol version mismatch: this client speaks {client}, stictiond at prefix '{prefix}' {daemon}"
    )]
    VersionMismatch {
        /// The prefix asked.
        prefix: String,
        /// This client's [`PROTOCOL_VERSION`].
        client: u32,
        /// The daemon's, when it could tell (0: unknown, the wire types differ).
        daemon: u32,
    },
    /// The daemon answered with an error.
    #[error("stictiond answered {status:?}: {}", body.message)]
    Refused {
        /// The response status.
        status: ResponseStatus,
        /// The daemon's explanation.
        body: ErrorBody,
    },
    /// The response could not be decoded.
    #[error("cannot decode the daemon's response: {0}")]
    Decode(String),
    /// iceoryx2 failed.
    #[error("{0}")]
    Ipc(String),
}

/// A decoded response: the header (model version, frame sequence) and the body.
#[derive(Debug, Clone)]
pub struct Answer<T> {
    /// Model version and frame sequence the answer was computed from.
    pub header: ResponseHeader,
    /// The body.
    pub body: T,
}

/// A connection to one daemon's query service.
///
/// ```no_run
/// use std::time::Duration;
/// use stiction_client::QueryClient;
/// use stiction_shared::ServiceNames;
///
/// let client = QueryClient::connect(&ServiceNames::default(), None)?;
/// let status = client.status(Duration::from_secs(1))?;
/// println!("{} frames accepted", status.body.frames_accepted);
/// # Ok::<(), stiction_client::QueryError>(())
/// ```
#[derive(Debug)]
pub struct QueryClient {
    prefix: String,
    client: Client<ipc::Service, QueryRequest, (), [u8], ResponseHeader>,
    request_notifier: Notifier<ipc::Service>,
    response_listener: Listener<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl QueryClient {
    /// Connects to the daemon serving `names`; fails at once with [`QueryError::NoDaemon`]
    /// when none does.
    pub fn connect(
        names: &ServiceNames,
        iceoryx2_config: Option<&Path>,
    ) -> Result<Self, QueryError> {
        let prefix = names.prefix().to_owned();
        let no_daemon = || QueryError::NoDaemon {
            prefix: prefix.clone(),
        };
        let map = |e: ServiceError| match e {
            ServiceError::DoesNotExist(_) => no_daemon(),
            ServiceError::IncompatibleTypes(_) => QueryError::VersionMismatch {
                prefix: prefix.clone(),
                client: PROTOCOL_VERSION,
                daemon: 0,
            },
            other => QueryError::Ipc(other.to_string()),
        };
        let node = services::create_node("stiction-client", iceoryx2_config, false)
            .map_err(|e| QueryError::Ipc(e.to_string()))?;
        let query = services::query(&node, names, Access::Open).map_err(map)?;
        // A service left behind by a daemon that died has no server.
        if query.dynamic_config().number_of_servers() == 0 {
            return Err(no_daemon());
        }
        let client = query
            .client_builder()
            .create()
            .map_err(|e| QueryError::Ipc(format!("cannot create a query client: {e:?}")))?;
        let request_notifier = services::event(&node, &names.query(), Access::Open)
            .map_err(map)?
            .notifier_builder()
            .create()
            .map_err(|e| QueryError::Ipc(format!("cannot notify the daemon: {e:?}")))?;
        let response_listener = services::event(&node, &names.query_responses(), Access::Open)
            .map_err(map)?
            .listener_builder()
            .create()
            .map_err(|e| QueryError::Ipc(format!("cannot listen for responses: {e:?}")))?;
        Ok(Self {
            prefix,
            client,
            request_notifier,
            response_listener,
            _node: node,
        })
    }

    /// Sends `request` and waits up to `timeout` for the response: its header and raw body.
    pub fn call(
        &self,
        request: &QueryRequest,
        timeout: Duration,
    ) -> Result<(ResponseHeader, Vec<u8>), QueryError> {
        let deadline = Instant::now() + timeout;
        let pending = self
            .client
            .send_copy(*request)
            .map_err(|e| QueryError::Ipc(format!("cannot send the request: {e:?}")))?;
        self.request_notifier
            .notify()
            .map_err(|e| QueryError::Ipc(format!("cannot wake the daemon: {e:?}")))?;
        loop {
            match pending.receive() {
                Ok(Some(response)) => {
                    let header = *response.user_header();
                    return Ok((header, response.payload().to_vec()));
                }
                Ok(None) => {}
                Err(e) => return Err(QueryError::Ipc(format!("cannot receive: {e:?}"))),
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(QueryError::Timeout {
                    prefix: self.prefix.clone(),
                    timeout,
                });
            }
            // May return early, even with nothing: the loop re-checks against the deadline.
            let _ = self.response_listener.timed_wait(|_| {}, deadline - now);
        }
    }

    /// Sends `request` and decodes a successful answer's body as `T`.
    pub fn ask<T: for<'de> serde::Deserialize<'de>>(
        &self,
        request: &QueryRequest,
        timeout: Duration,
    ) -> Result<Answer<T>, QueryError> {
        let (header, body) = self.call(request, timeout)?;
        if header.protocol_version != PROTOCOL_VERSION {
            return Err(QueryError::VersionMismatch {
                prefix: self.prefix.clone(),
                client: PROTOCOL_VERSION,
                daemon: header.protocol_version,
            });
        }
        let status = ResponseStatus::from_u32(header.status).ok_or_else(|| {
            QueryError::Decode(format!("unknown response status {}", header.status))
        })?;
        if status != ResponseStatus::Ok {
            let body =
                decode_body::<ErrorBody>(&body).map_err(|e| QueryError::Decode(e.to_string()))?;
            if status == ResponseStatus::VersionMismatch {
                return Err(QueryError::VersionMismatch {
                    prefix: self.prefix.clone(),
                    client: PROTOCOL_VERSION,
                    daemon: header.protocol_version,
                });
            }
            return Err(QueryError::Refused { status, body });
        }
        let body = decode_body::<T>(&body).map_err(|e| QueryError::Decode(e.to_string()))?;
        Ok(Answer { header, body })
    }

    /// The daemon's status.
    pub fn status(&self, timeout: Duration) -> Result<Answer<StatusReport>, QueryError> {
        self.ask(&QueryRequest::new(QueryKind::Status), timeout)
    }

    /// The best extraction under the configured limits, or `limits` (force N, torque N·m);
    /// `None` when nothing is feasible.
    pub fn best(
        &self,
        limits: Option<[f64; 2]>,
        timeout: Duration,
    ) -> Result<Answer<Option<BestReport>>, QueryError> {
        let mut request = QueryRequest::new(QueryKind::Best);
        if let Some([force, torque]) = limits {
            request.flags |= QueryRequest::FLAG_LIMITS;
            request.max_force_n = force;
            request.max_torque_nm = torque;
        }
        self.ask(&request, timeout)
    }

    /// Every object of the model (without manifolds).
    pub fn objects(&self, timeout: Duration) -> Result<Answer<Vec<ObjectReport>>, QueryError> {
        self.ask(&QueryRequest::new(QueryKind::Objects), timeout)
    }

    /// Reports that object `id` was (or, `succeeded = false`, was not) taken out, with the
    /// wrench measured at the wrist while holding it and the peak force as it came free,
    /// if known: the daemon journals it and refines its density and friction priors.
    pub fn extracted(
        &self,
        id: u64,
        succeeded: bool,
        wrench: Option<[f64; 6]>,
        breakaway: Option<[f64; 3]>,
        timeout: Duration,
    ) -> Result<Answer<ExtractionReport>, QueryError> {
        let mut request = QueryRequest::new(QueryKind::Extracted);
        request.object_id = id;
        if !succeeded {
            request.flags |= QueryRequest::FLAG_FAILED;
        }
        if let Some(w) = wrench {
            request.flags |= QueryRequest::FLAG_WRENCH;
            request.wrench = w;
        }
        if let Some(b) = breakaway {
            request.flags |= QueryRequest::FLAG_BREAKAWAY;
            request.breakaway = b;
        }
        self.ask(&request, timeout)
    }

    /// Waits until the daemon's model version exceeds `min_version`, at most `timeout`
    /// (the daemon's answer then is [`QueryError::Refused`] with `StaleModel`); returns the
    /// new version.
    pub fn wait_for_version(
        &self,
        min_version: u64,
        timeout: Duration,
    ) -> Result<Answer<u64>, QueryError> {
        let mut request = QueryRequest::new(QueryKind::WaitForVersion);
        request.min_version = min_version;
        request.timeout_ms = u32::try_from(timeout.as_millis()).unwrap_or(u32::MAX);
        // The daemon answers at its deadline; allow for its tick and the trip.
        self.ask(&request, timeout + Duration::from_secs(2))
    }

    /// One object, with its manifold samples.
    pub fn object(&self, id: u64, timeout: Duration) -> Result<Answer<ObjectReport>, QueryError> {
        let mut request = QueryRequest::new(QueryKind::Object);
        request.object_id = id;
        self.ask(&request, timeout)
    }
}
