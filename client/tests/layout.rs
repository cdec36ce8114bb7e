//! Each wire type's exact layout is tied to its versioned iceoryx2 type name.
//!
//! iceoryx2 matches a service's types by name, size and alignment only: two builds whose
//! `DeviationRequest` differ in field order, or in a field's type of the same size, would
//! connect and misread each other. So every published name has one recorded layout
//! fingerprint here (field names, types, offsets and sizes, with no hidden padding); changing
//! a layout without bumping the name's version fails, and says what to do.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use core::mem::{align_of, offset_of, size_of};
use tandem_client::{DeviationRequest, MAX_PATH_POINTS, PlanResponse, RequestHeader, WireType};

const MAX_WAYPOINTS: usize = tandem_client::wire::MAX_WAYPOINTS;

/// The published names and the fingerprint of the one layout each stands for, recorded from
/// the layouts docs/PROTOCOL.md publishes (the fingerprint of `Layout::describe`). A new
/// version adds a line (old lines stay: they record what the old name meant).
const PUBLISHED: &[(&str, u64)] = &[
    ("tandem::RequestHeader.v1", 0x94a3_dbd6_d0ef_f52b),
    ("tandem::DeviationRequest.v1", 0x7e8c_19b7_3d02_b098),
    ("tandem::PlanResponse.v2", 0x6f75_6d62_dac0_88e9),
];

#[derive(Debug)]
struct Layout {
    name: &'static str,
    size: usize,
    align: usize,
    /// (field, type as written, offset, size)
    fields: Vec<(&'static str, &'static str, usize, usize)>,
}

/// The layout of `$t` from its fields as listed; each field's type is checked by the compiler,
/// and a field left out shows as a gap.
macro_rules! layout {
    ($t:ty { $($field:ident : $ft:ty),* $(,)? }) => {{
        $( let _: fn(&$t) -> &$ft = |x| &x.$field; )*
        Layout {
            name: <$t as WireType>::TYPE_NAME,
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$((stringify!($field), stringify!($ft), offset_of!($t, $field), size_of::<$ft>())),*],
        }
    }};
}

impl Layout {
    /// One line per field, in offset order: what the fingerprint is taken of.
    fn describe(&self) -> String {
        let mut fields = self.fields.clone();
        fields.sort_by_key(|f| f.2);
        let mut text = format!("size {} align {}\n", self.size, self.align);
        for (name, ty, offset, size) in fields {
            text += &format!("{offset:>5} {size:>5} {name}: {}\n", ty.split_whitespace().collect::<String>());
        }
        text
    }

    /// Fields back to back from offset 0 to the end: no padding a new field could hide in.
    fn gaps(&self) -> Vec<String> {
        let mut fields = self.fields.clone();
        fields.sort_by_key(|f| f.2);
        let mut at = 0;
        let mut gaps = Vec::new();
        for (name, _, offset, size) in fields {
            if offset != at {
                gaps.push(format!(
                    "{} bytes unaccounted for before `{name}` at {offset}",
                    offset as isize - at as isize
                ));
            }
            at = offset + size;
        }
        if at != self.size {
            gaps.push(format!("{} bytes unaccounted for at the end (from {at})", self.size - at));
        }
        gaps
    }

    /// FNV-1a (64 bit) of [`Layout::describe`]: stable across Rust versions and platforms.
    fn fingerprint(&self) -> u64 {
        self.describe().bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
    }
}

fn layouts() -> Vec<Layout> {
    vec![
        layout!(RequestHeader { wake_listener: u128 }),
        layout!(DeviationRequest {
            request_id: u64,
            sent_at_ns: u64,
            deadline_ns: u64,
            seed: u64,
            budget_ns: u64,
            theta0: f64,
            path: [[f64; 2]; MAX_PATH_POINTS],
            path_len: u32,
            planner: u8,
            reserved: [u8; 3],
        }),
        layout!(PlanResponse {
            request_id: u64,
            received_at_ns: u64,
            sent_at_ns: u64,
            time_ms: f64,
            inference_ms: f64,
            iterations: u64,
            collision_checks: u64,
            reach_s: f64,
            min_clearance: f64,
            total_rotation: f64,
            waypoints: [[f64; 2]; MAX_WAYPOINTS],
            robot_path: [[f64; 2]; MAX_WAYPOINTS],
            theta_at_vertices: [f64; MAX_PATH_POINTS],
            waypoint_len: u32,
            vertex_len: u32,
            status: u8,
            planner: u8,
            reason: u8,
            flags: u8,
            reserved: [u8; 4],
        }),
    ]
}

#[test]
fn every_field_is_listed_and_nothing_hides_in_padding() {
    for layout in layouts() {
        assert!(layout.gaps().is_empty(), "{}: {:?}\n{}", layout.name, layout.gaps(), layout.describe());
    }
}

#[test]
fn a_layout_change_bumps_the_type_name_version() {
    let mut failures = Vec::new();
    for layout in layouts() {
        let print = layout.fingerprint();
        match PUBLISHED.iter().find(|(name, _)| *name == layout.name) {
            None => failures.push(format!(
                "`{}` is a new type name: add (\"{}\", {print:#018x}) to PUBLISHED in client/tests/layout.rs and \
                 publish its layout in docs/PROTOCOL.md. Its layout:\n{}",
                layout.name,
                layout.name,
                layout.describe()
            )),
            Some(&(_, published)) if published != print => failures.push(format!(
                "the layout of `{}` changed (fingerprint {print:#018x}, published {published:#018x}) but its name \
                 did not: iceoryx2 would connect old and new peers and they would misread each other. Bump the \
                 version in the type's #[type_name] and WireType::TYPE_NAME (e.g. .v1 -> .v2), add the new name \
                 with fingerprint {print:#018x} to PUBLISHED, update layouts_are_the_published_ones in \
                 client/src/wire.rs and the layout tables in docs/PROTOCOL.md. The layout now:\n{}",
                layout.name,
                layout.describe()
            )),
            Some(_) => {}
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// `WireType::TYPE_NAME` is what iceoryx2 sees (the `#[type_name]` attribute), read back from
/// a process-local service.
#[test]
fn type_names_match_what_iceoryx2_sees() {
    use iceoryx2::prelude::*;
    let node =
        NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<local::Service>().unwrap();
    let name = ServiceName::new(&format!("tandem-layout-test-{}", std::process::id())).unwrap();
    let service = node
        .service_builder(&name)
        .request_response::<DeviationRequest, PlanResponse>()
        .request_user_header::<RequestHeader>()
        .create()
        .unwrap();
    let config = service.static_config();
    let request = config.request_message_type_details();
    let response = config.response_message_type_details();
    assert_eq!(request.payload.type_name().to_string(), DeviationRequest::TYPE_NAME);
    assert_eq!(request.user_header.type_name().to_string(), RequestHeader::TYPE_NAME);
    assert_eq!(response.payload.type_name().to_string(), PlanResponse::TYPE_NAME);
}
