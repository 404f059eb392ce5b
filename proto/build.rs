//! Compiles the schema with a vendored `protoc` (unless the user sets PROTOC),
//! so a fresh machine needs nothing installed, and keeps the
//! FileDescriptorSet that MCAP logs embed as their schema data.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY: build scripts are single-threaded at this point.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("caadrl_descriptor.bin"))
        .compile_protos(&["caadrl/v1/caadrl.proto"], &["."])?;
    println!("cargo:rerun-if-changed=caadrl/v1/caadrl.proto");
    Ok(())
}
