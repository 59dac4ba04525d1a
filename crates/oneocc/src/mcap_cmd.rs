//! `oneocc predict --mcap IN.mcap --topic TOPIC --out OUT.mcap`: a robot's recording through the
//! model. Every `sensor_msgs/msg/CompressedImage` (PNG or JPEG) or `sensor_msgs/msg/Image`
//! (rgb8, bgr8) on the topic (ROS 2 CDR) gives one `sensor_msgs/msg/PointCloud2` on
//! `/oneocc/occupancy` (the occupied voxel centres, FLOAT32 x y z and a UINT8 `label`, in the
//! grid frame `--frame-id`) and its picture as a PNG `CompressedImage` on `/oneocc/picture`,
//! both stamped with the input message's header stamp and log time. With a PAL model and
//! `--calib` the topic carries the raw annulus. The output lands whole or not at all.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Cursor;
use std::path::Path;

use anyhow::{Context, Result, bail};
use oneocc::Predictor;
use oneocc::infer::{TINY, TINY_QUADOCC};
use oneocc::ros::{self, Header, LabelledPoint};
use staging::Staged;
use voxel::{CartesianGrid, LabelVolume};

use crate::predict_cmd::PredictArgs;

/// Topic of the occupancy clouds.
pub const OCCUPANCY_TOPIC: &str = "/oneocc/occupancy";
/// Topic of the pictures.
pub const PICTURE_TOPIC: &str = "/oneocc/picture";

/// The occupied voxels of `labels` as points at their centroids in `grid`.
pub fn occupied_points(labels: &LabelVolume, grid: &CartesianGrid) -> Vec<LabelledPoint> {
    let [nx, ny, nz] = grid.dims();
    let mut points = Vec::new();
    for ijk in (0..nx).flat_map(|i| (0..ny).flat_map(move |j| (0..nz).map(move |k| [i, j, k]))) {
        let label = labels.as_slice()[grid.linear(ijk)];
        if label != voxel::EMPTY && label != voxel::UNKNOWN {
            points.push(LabelledPoint {
                xyz: grid.centroid(ijk).as_vec3().to_array(),
                label,
            });
        }
    }
    points
}

fn check_flags(args: &PredictArgs) -> Result<()> {
    if args.er.is_some() || args.raw.is_some() {
        bail!("--mcap reads its frames from the bag: drop --er and --raw");
    }
    if args.config.is_some() || args.weights.is_some() {
        bail!("with --mcap name the model with --model NAME|DIR");
    }
    if args.png.is_some()
        || args.probs
        || args.temporal > 1
        || args.fov.is_some()
        || args.calib_noise.is_some()
    {
        bail!(
            "--mcap writes clouds and pictures into its --out bag: --png, --probs, --temporal, --fov and --calib-noise do not apply"
        );
    }
    if args.out.extension().is_none_or(|e| e != "mcap") {
        bail!(
            "{}: with --mcap, --out is the output .mcap file",
            args.out.display()
        );
    }
    Ok(())
}

pub fn run(args: &PredictArgs, input: &Path, topic: &str) -> Result<()> {
    check_flags(args)?;
    let default = if args.calib.is_some() {
        TINY_QUADOCC
    } else {
        TINY
    };
    let model = args.model.as_deref().unwrap_or(default);
    let mut predictor = Predictor::new(model, args.backend, args.calib.as_deref(), args.annulus)?;
    predictor.set_frame_id(&args.frame_id);
    let raw_frames = args.calib.is_some();
    eprintln!("predict: model {model}, backend {}", predictor.backend());
    let bytes =
        std::fs::read(input).with_context(|| format!("{}: cannot read", input.display()))?;
    let name = input.display();
    let mut out = mcap::Writer::new(Cursor::new(Vec::new())).context("MCAP writer")?;
    let cloud_schema = out.add_schema(
        ros::POINT_CLOUD2,
        "ros2msg",
        ros::point_cloud2_schema().as_bytes(),
    )?;
    let picture_schema = out.add_schema(
        ros::COMPRESSED_IMAGE,
        "ros2msg",
        ros::compressed_image_schema().as_bytes(),
    )?;
    let cloud_channel = out.add_channel(cloud_schema, OCCUPANCY_TOPIC, "cdr", &BTreeMap::new())?;
    let picture_channel =
        out.add_channel(picture_schema, PICTURE_TOPIC, "cdr", &BTreeMap::new())?;
    let mut topics = BTreeSet::new();
    let mut frames = 0u32;
    let frame_id = predictor.grid().frame_id.clone();
    let cartesian = predictor.config().cartesian_grid()?;
    let palette = predictor.config().classes.set().palette;
    let stream =
        mcap::MessageStream::new(&bytes).with_context(|| format!("{name}: not an MCAP file"))?;
    for message in stream {
        let message = message.with_context(|| format!("{name}: malformed MCAP"))?;
        let channel = &message.channel;
        if channel.topic != topic {
            topics.insert(channel.topic.clone());
            continue;
        }
        let at = || format!("{name}: message {} on {topic}", message.sequence);
        if channel.message_encoding != "cdr" {
            bail!(
                "{}: encoding `{}` (ROS 2 CDR is read)",
                at(),
                channel.message_encoding
            );
        }
        let Some(schema) = &channel.schema else {
            bail!("{}: the channel has no schema", at());
        };
        let (header, image) = ros::decode_image(&schema.name, &message.data).with_context(at)?;
        let label = format!("{} (stamp {}.{:09})", at(), header.sec, header.nanosec);
        let prediction = if raw_frames {
            predictor.predict_raw(&image, &label, false)?
        } else {
            predictor.predict_er(&image, &label, false)?
        };
        let stamped = Header {
            frame_id: frame_id.clone(),
            ..header
        };
        let cloud =
            ros::encode_point_cloud(&stamped, &occupied_points(&prediction.labels, &cartesian))?;
        let mut png = Vec::new();
        crate::picture::bev(&prediction.labels, &cartesian, palette)
            .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .context("picture")?;
        let picture = ros::encode_compressed_image(&stamped, "png", &png)?;
        for (channel_id, data) in [(cloud_channel, cloud), (picture_channel, picture)] {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: frames,
                log_time: message.log_time,
                publish_time: message.publish_time,
            };
            out.write_to_known_channel(&header, &data)?;
        }
        frames += 1;
    }
    if frames == 0 {
        let list: Vec<String> = topics.into_iter().collect();
        bail!(
            "{name}: no message on topic {topic} (its topics: {})",
            list.join(", ")
        );
    }
    out.finish().context("MCAP writer")?;
    let bytes = out.into_inner().into_inner();
    let staged = Staged::new();
    staged
        .write(&args.out, &bytes)
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    crate::io::commit(staged)?;
    eprintln!(
        "wrote {frames} clouds ({OCCUPANCY_TOPIC}) and pictures ({PICTURE_TOPIC}) into {}",
        args.out.display()
    );
    Ok(())
}
