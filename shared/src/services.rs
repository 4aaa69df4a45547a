//! The one place where each iceoryx2 service of a daemon is defined.
//!
//! QoS given when a service is created are fixed for its life; when it is opened they are
//! minimum requirements. Defining every service here, and nowhere else, keeps every process
//! of a deployment asking for the same thing.

use core::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::builder::request_response::RequestResponseOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{FrameHeader, ModelSummary, QueryRequest, ResponseHeader, ServiceNames};

/// The depth frame service.
pub type FrameService = publish_subscribe::PortFactory<ipc::Service, [u16], FrameHeader>;
/// The query service.
pub type QueryService =
    request_response::PortFactory<ipc::Service, QueryRequest, (), [u8], ResponseHeader>;
/// An event service.
pub type EventService = event::PortFactory<ipc::Service>;
/// The model-update announcements: one [`ModelSummary`] per model change.
pub type ModelService = publish_subscribe::PortFactory<ipc::Service, ModelSummary, ()>;

/// How many processes may publish frames at once (a driver, a replay, a test publisher).
pub const MAX_FRAME_PUBLISHERS: usize = 4;
/// How many processes may subscribe to frames at once (the daemon, `stiction record`, a spare).
///
/// Each publisher preallocates `subscribers × (buffer + borrowed) + loans` samples, so this
/// bounds shared memory: 3 × (2 + 2) + 2 = 14 frames, 11 MB at 848×480.
pub const MAX_FRAME_SUBSCRIBERS: usize = 3;
/// Frames a subscriber's queue holds. With safe overflow the newest replace the oldest, so
/// the publisher never blocks and a slow daemon sees the latest frames.
pub const FRAME_BUFFER: usize = 2;
/// Frames a subscriber may hold at once.
pub const FRAME_BORROWED: usize = 2;
/// Clients of the query service at once.
pub const MAX_QUERY_CLIENTS: usize = 32;
/// Requests one client may have open at once.
pub const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 4;

/// The event id the daemon's frame listener is woken with for each frame.
pub const EVENT_FRAME: EventId = EventId::new(1);
/// The event id a frame publisher sends when it is created.
pub const EVENT_PUBLISHER_CREATED: EventId = EventId::new(2);
/// The event id sent when a frame publisher's notifier is dropped.
pub const EVENT_PUBLISHER_DROPPED: EventId = EventId::new(3);
/// The event id sent when a frame publisher is found dead.
pub const EVENT_PUBLISHER_DEAD: EventId = EventId::new(4);

/// Whether to create a service that does not exist yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Open it, or create it when it does not exist (the daemon, frame publishers).
    OpenOrCreate,
    /// Only open it: its absence means its owner is not running (query clients).
    Open,
}

/// Why a service could not be opened or created.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceError {
    /// The name is not a valid iceoryx2 service name.
    #[error("'{0}' is not a valid service name")]
    BadName(String),
    /// [`Access::Open`] found no such service: nobody offers it.
    #[error("no service '{0}'")]
    DoesNotExist(String),
    /// The service exists with other types: the other side was built against another
    /// version of this contract.
    #[error(
        "service '{0}' exists with other types: the process that made it speaks another stiction protocol"
    )]
    IncompatibleTypes(String),
    /// Any other failure, as iceoryx2 names it.
    #[error("cannot open service '{name}': {reason}")]
    Other {
        /// The service.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

fn service_name(name: &str) -> Result<iceoryx2::service::service_name::ServiceName, ServiceError> {
    name.try_into()
        .map_err(|_| ServiceError::BadName(name.to_owned()))
}

fn classify(name: &str, debug: String, does_not_exist: bool, incompatible: bool) -> ServiceError {
    if does_not_exist {
        ServiceError::DoesNotExist(name.to_owned())
    } else if incompatible {
        ServiceError::IncompatibleTypes(name.to_owned())
    } else {
        ServiceError::Other {
            name: name.to_owned(),
            reason: debug,
        }
    }
}

/// The [`ServiceError`] of a publish-subscribe service `name` that could not be opened
/// or created.
fn pub_sub_error(name: &str, e: PublishSubscribeOpenOrCreateError) -> ServiceError {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as O;
    let open = match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(o) => Some(o),
        _ => None,
    };
    classify(
        name,
        format!("{e:?}"),
        open == Some(O::DoesNotExist),
        open == Some(O::IncompatibleTypes),
    )
}

/// The depth frame service.
pub fn frames(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<FrameService, ServiceError> {
    let name = names.frames();
    let builder = node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<[u16]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(FRAME_BUFFER)
        .subscriber_max_borrowed_samples(FRAME_BORROWED)
        .max_publishers(MAX_FRAME_PUBLISHERS)
        .max_subscribers(MAX_FRAME_SUBSCRIBERS);
    let result = match access {
        Access::OpenOrCreate => builder.open_or_create(),
        Access::Open => builder
            .open()
            .map_err(PublishSubscribeOpenOrCreateError::from),
    };
    result.map_err(|e| pub_sub_error(&name, e))
}

/// The query service.
pub fn query(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<QueryService, ServiceError> {
    let name = names.query();
    let builder = node
        .service_builder(&service_name(&name)?)
        .request_response::<QueryRequest, [u8]>()
        .response_user_header::<ResponseHeader>()
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .max_active_requests_per_client(MAX_ACTIVE_REQUESTS_PER_CLIENT)
        .max_response_buffer_size(2)
        .max_servers(1)
        .max_clients(MAX_QUERY_CLIENTS)
        .max_nodes(MAX_QUERY_CLIENTS + 4);
    let result = match access {
        Access::OpenOrCreate => builder.open_or_create(),
        Access::Open => builder
            .open()
            .map_err(RequestResponseOpenOrCreateError::from),
    };
    result.map_err(|e| {
        use iceoryx2::service::builder::request_response::RequestResponseOpenError as O;
        let open = match e {
            RequestResponseOpenOrCreateError::RequestResponseOpenError(o) => Some(o),
            _ => None,
        };
        classify(
            &name,
            format!("{e:?}"),
            open == Some(O::DoesNotExist),
            open == Some(O::IncompatibleRequestOrResponseType),
        )
    })
}

/// The model-update service: the daemon publishes a [`ModelSummary`] on every model change
/// (and notifies the event of the same name); a watcher that falls behind keeps the newest.
pub fn model_updates(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<ModelService, ServiceError> {
    let name = names.model_updated();
    let builder = node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<ModelSummary>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(MODEL_BUFFER)
        .max_publishers(1)
        .max_subscribers(MAX_QUERY_CLIENTS);
    let result = match access {
        Access::OpenOrCreate => builder.open_or_create(),
        Access::Open => builder
            .open()
            .map_err(PublishSubscribeOpenOrCreateError::from),
    };
    result.map_err(|e| pub_sub_error(&name, e))
}

/// Model updates a watcher's queue holds (the newest win).
pub const MODEL_BUFFER: usize = 16;

/// An event service: `frames` wakes the daemon for frames, `query` for requests,
/// `query_responses` wakes clients, `model_updated` announces model changes.
pub fn event(
    node: &Node<ipc::Service>,
    name: &str,
    access: Access,
) -> Result<EventService, ServiceError> {
    let builder = node
        .service_builder(&service_name(name)?)
        .event()
        .max_notifiers(MAX_QUERY_CLIENTS + MAX_FRAME_PUBLISHERS)
        .max_listeners(MAX_QUERY_CLIENTS + 4)
        .max_nodes(MAX_QUERY_CLIENTS + 8)
        .event_id_max_value(16)
        .notifier_created_event(EVENT_PUBLISHER_CREATED)
        .notifier_dropped_event(EVENT_PUBLISHER_DROPPED)
        .notifier_dead_event(EVENT_PUBLISHER_DEAD);
    let result = match access {
        Access::OpenOrCreate => builder.open_or_create(),
        Access::Open => builder.open().map_err(EventOpenOrCreateError::from),
    };
    result.map_err(|e| {
        use iceoryx2::service::builder::event::EventOpenError as O;
        let open = match e {
            EventOpenOrCreateError::EventOpenError(o) => Some(o),
            _ => None,
        };
        classify(name, format!("{e:?}"), open == Some(O::DoesNotExist), false)
    })
}

/// Retries `make` while a crashed creator's half-made service is being cleaned up.
///
/// A process killed while creating a service leaves it "in flux" or corrupted for a moment;
/// iceoryx2 resolves most of it on the next attempt.
pub fn with_retries<T>(
    mut make: impl FnMut() -> Result<T, ServiceError>,
    attempts: u32,
    pause: Duration,
) -> Result<T, ServiceError> {
    let mut last = None;
    for _ in 0..attempts.max(1) {
        match make() {
            Ok(v) => return Ok(v),
            Err(e @ ServiceError::Other { .. }) => {
                last = Some(e);
                std::thread::sleep(pause);
            }
            Err(e) => return Err(e),
        }
    }
    Err(last.expect("at least one attempt"))
}

/// Why a node could not be created.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The iceoryx2 config file is missing or invalid.
    #[error("iceoryx2 config {file}: {reason}")]
    Config {
        /// The file.
        file: std::path::PathBuf,
        /// iceoryx2's reason.
        reason: String,
    },
    /// iceoryx2 refused to create the node.
    #[error("cannot create an iceoryx2 node: {0}")]
    Create(String),
}

/// Creates this process's iceoryx2 node.
///
/// With `iceoryx2_config` the node uses that file; without, iceoryx2's built-in defaults.
/// Never iceoryx2's implicit lookup, which reads `$PWD/config/iceoryx2.toml` and so would
/// make a process's shared-memory root depend on where it was started.
///
/// `handle_signals` lets iceoryx2 catch SIGINT/SIGTERM (the daemon's WaitSet reports them);
/// short-lived clients leave signals alone.
pub fn create_node(
    name: &str,
    iceoryx2_config: Option<&std::path::Path>,
    handle_signals: bool,
) -> Result<Node<ipc::Service>, NodeError> {
    let config = match iceoryx2_config {
        Some(file) => {
            let config_error = |reason: String| NodeError::Config {
                file: file.to_owned(),
                reason,
            };
            let text = file
                .to_str()
                .ok_or_else(|| config_error("path is not UTF-8".into()))?;
            let path = FilePath::new(text.as_bytes())
                .map_err(|e| config_error(format!("not a valid path ({e:?})")))?;
            iceoryx2::config::Config::from_file(&path)
                .map_err(|e| config_error(format!("{e:?}")))?
        }
        None => iceoryx2::config::Config::default(),
    };
    let mode = if handle_signals {
        SignalHandlingMode::HandleTerminationRequests
    } else {
        SignalHandlingMode::Disabled
    };
    let node_name = NodeName::new(name).map_err(|e| NodeError::Create(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(mode)
        .create::<ipc::Service>()
        .map_err(|e| NodeError::Create(format!("{e:?}")))
}
