//! The service's wire contracts, one module per version of the API: what a client sends and
//! is answered, apart from the domain's types (which can change without breaking a client).
//! Each version holds its REST JSON and its protobuf conversions, both ways.

pub mod v1;
