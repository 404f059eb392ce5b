//! A malicious gRPC client: every kind of bad input the learner must refuse,
//! sent over real connections, and the status each call got back.

use super::procs::{batch, tokio_stream};
use prost::bytes::{Buf, BufMut};
use proto::v1;
use proto::v1::learner_client::LearnerClient;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use transport::intake::RejectReason;

/// Batches that decode but fail the learner's checks, each with the reason
/// it must be counted under. One honest batch follows them in the test.
pub fn bad_batches(run: &str) -> Vec<(RejectReason, v1::TrajectoryBatch)> {
    let (_, good) = batch(run, 2);
    let with = |f: &dyn Fn(&mut v1::TrajectoryBatch)| {
        let mut m = good.clone();
        f(&mut m);
        m
    };
    vec![
        // Sizes that disagree: one rollout short of 5 per instance.
        (RejectReason::WrongSize, with(&|m| drop(m.rollouts.pop()))),
        // A pdp20 instance in a pdp10 run.
        (
            RejectReason::WrongSize,
            with(&|m| m.instances[0].coords.extend([0.5; 20])),
        ),
        (RejectReason::NonFinite, with(&|m| m.instances[1].coords[4] = f32::NAN)),
        (RejectReason::NonFinite, with(&|m| m.rollouts[2].cost = f64::INFINITY)),
        (
            RejectReason::NonFinite,
            with(&|m| m.rollouts[0].behaviour_log_prob = f64::NAN),
        ),
        // Node 99 does not exist in a pdp10 instance.
        (RejectReason::InfeasibleTour, with(&|m| m.rollouts[1].actions[4] = 99)),
        // Delivery 6 before its pickup 1.
        (
            RejectReason::InfeasibleTour,
            with(&|m| m.rollouts[3].actions.swap(0, 5)),
        ),
        (RejectReason::WrongCost, with(&|m| m.rollouts[7].cost += 0.5)),
    ]
}

/// Pushes `batches` on one stream and returns its summary.
pub fn push(
    url: &str,
    batches: Vec<v1::TrajectoryBatch>,
) -> impl Future<Output = Result<v1::PushSummary, tonic::Status>> + Send + 'static {
    let url = url.to_string();
    async move {
        let mut c = LearnerClient::connect(url)
            .await
            .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
        c.push_trajectories(tokio_stream(batches)).await.map(|r| r.into_inner())
    }
}

/// Pushes raw bytes as one message of the PushTrajectories stream, so the
/// learner sees something that is not a TrajectoryBatch at all.
pub async fn push_raw(url: &str, message: Vec<u8>) -> Result<(), tonic::Status> {
    let channel = tonic::transport::Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let path = tonic::codegen::http::uri::PathAndQuery::from_static("/caadrl.v1.Learner/PushTrajectories");
    let request = tonic::Request::new(tokio_stream::iter(vec![message]));
    grpc.client_streaming(request, path, Raw).await.map(|_| ())
}

/// Bytes in, bytes out: a codec that leaves messages as they are.
#[derive(Clone, Copy, Default)]
struct Raw;

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        Ok(Some(src.copy_to_bytes(src.remaining()).to_vec()))
    }
}
