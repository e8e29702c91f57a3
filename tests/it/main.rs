//! Integration tests, one binary: `cargo test --test it`.

mod auth;
mod bad_input;
mod batching;
mod budget;
mod cli;
mod deploy;
mod distance;
mod fleet;
mod fuzz;
mod grpc;
mod helpers;
mod instance;
mod loadtest;
mod maps;
mod onnx;
mod openapi;
mod policies;
mod process;
mod replicas;
mod retries;
mod service;
mod sim;
mod store;
mod structure;
mod telemetry;
mod tls;
