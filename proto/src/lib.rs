//! The wire schema shared by gRPC, iceoryx2 and MCAP.
//!
//! Not built yet: the protobuf package and its generated code arrive with the
//! actor-learner issue. The crate exists so the workspace has the layout the
//! project settled on.
