//! Compiles proto/mrta/v1/*.proto with the protoc binary vendored by `protoc-bin-vendored`
//! (nothing to install), plus a file descriptor set for gRPC server reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY: build scripts are single-threaded; prost-build reads PROTOC from the environment
    unsafe { std::env::set_var("PROTOC", protoc) };
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("mrta_descriptor.bin"))
        // undecodable messages are INVALID_ARGUMENT, not INTERNAL (src/proto/codec.rs)
        .codec_path("crate::proto::codec::StrictCodec")
        .compile_protos(&["../../proto/mrta/v1/mrta.proto"], &["../../proto"])?;
    println!("cargo:rerun-if-changed=../../proto");
    Ok(())
}
