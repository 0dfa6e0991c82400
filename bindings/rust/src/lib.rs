//! The Black Lion Delegate and Router for Rust: a node of a lock-stepped Black Lion run, on
//! libzmq (the `zmq` crate) for the data plane and `prost` for protobuf. It follows
//! docs/protocol.md (the wire protocol) rule for rule, as the Python
//! (src/blacklion/delegate.py), C++ (cpp/) and Go (bindings/go) Delegates do.
//!
//! - [`Core`]: the node rules without I/O (the twin of src/blacklion/protocol/node.py).
//! - [`Delegate`]: the sockets and the wait loop around a [`Core`].
//! - [`Router`]: the node's own code; [`Ports`] holds what it provides, wants and exposes.
//! - [`AsyncRouter`]: an async node's code, its application on a thread of its own talking to
//!   the run through an [`App`] (send, inbox, wait_until; lock-step by default).
//! - [`run_node`], [`run_async_node`]: the node's command line and environment, as the other
//!   Delegates.
//! - [`config::check_keys`]: a node's config refusing the keys it does not know, in the words
//!   of the other languages (`config.KEY: unknown key (known: ...)`).

mod async_node;
pub mod config;
mod core;
mod delegate;
mod link;
mod machine;
mod node;
mod router;
mod wire;

/// The generated protobuf code of proto/ (prost-build at build time, never committed).
pub mod pb {
    #[allow(clippy::all, missing_docs)]
    pub mod blacklion {
        pub mod v1 {
            include!(concat!(env!("OUT_DIR"), "/blacklion.v1.rs"));
        }
        pub mod bench {
            pub mod v1 {
                include!(concat!(env!("OUT_DIR"), "/blacklion.bench.v1.rs"));
            }
        }
        pub mod examples {
            pub mod v1 {
                include!(concat!(env!("OUT_DIR"), "/blacklion.examples.v1.rs"));
            }
        }
    }
}

pub use pb::blacklion::v1;

pub use crate::core::{Core, DataResult, Kind, Message, NodeError, Publication, Stats};
pub use async_node::{App, AsyncRouter};
pub use delegate::{
    Delegate, Options, EXIT_ABORTED, EXIT_CONTROLLER_LOST, EXIT_NODE_FAILURE, EXIT_OK,
    EXIT_PROTOCOL, EXIT_TERMINATED, PROBE_INTERVAL,
};
pub use machine::{transitions, Role, State, Transition, STATES};
pub use node::{parse_args, run_async_node, run_node, token_from_env, Args};
pub use router::{
    descriptor_set, float_text, Context, Ports, Router, RouterError, Variable, DESCRIPTORS,
};
pub use wire::{
    control_field, data_topic, encode_control, eot_topic, hello_topic, ready_topic, valid_name,
    PROTOCOL_VERSION,
};
