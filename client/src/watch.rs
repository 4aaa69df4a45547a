//! Model changes as they happen: the daemon announces every new model on its
//! `model_updated` service.

use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use stiction_shared::services::{self, Access, ServiceError};
use stiction_shared::{ModelSummary, ServiceNames};

use crate::QueryError;

/// A subscription to one daemon's model changes.
#[derive(Debug)]
pub struct ModelWatcher {
    subscriber: Subscriber<ipc::Service, ModelSummary, ()>,
    listener: Listener<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl ModelWatcher {
    /// Subscribes to the model changes of the daemon at `names` (the latest one, if any, is
    /// delivered first).
    pub fn connect(
        names: &ServiceNames,
        iceoryx2_config: Option<&Path>,
    ) -> Result<Self, QueryError> {
        let map = |e: ServiceError| match e {
            ServiceError::DoesNotExist(_) => QueryError::NoDaemon {
                prefix: names.prefix().to_owned(),
            },
            other => QueryError::Ipc(other.to_string()),
        };
        let node = services::create_node("stiction-watch", iceoryx2_config, false)
            .map_err(|e| QueryError::Ipc(e.to_string()))?;
        let subscriber = services::model_updates(&node, names, Access::Open)
            .map_err(map)?
            .subscriber_builder()
            .create()
            .map_err(|e| QueryError::Ipc(format!("cannot subscribe to model changes: {e:?}")))?;
        let listener = services::event(&node, &names.model_updated(), Access::Open)
            .map_err(map)?
            .listener_builder()
            .create()
            .map_err(|e| QueryError::Ipc(format!("cannot listen for model changes: {e:?}")))?;
        Ok(Self {
            subscriber,
            listener,
            _node: node,
        })
    }

    /// The next model change, waiting at most `timeout` (`None`: none came).
    pub fn next(&self, timeout: Duration) -> Result<Option<ModelSummary>, QueryError> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => return Ok(Some(*sample.payload())),
                Ok(None) => {}
                Err(e) => return Err(QueryError::Ipc(format!("cannot receive: {e:?}"))),
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // May return early: the loop re-checks against the deadline.
            let _ = self.listener.timed_wait(|_| {}, deadline - now);
        }
    }
}
