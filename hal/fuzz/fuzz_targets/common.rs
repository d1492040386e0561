// The metadata of both profiles the fuzzers decode packets with.
use ridgeline_hal::ouster::Metadata;

pub fn metadata() -> [Metadata; 2] {
    [
        include_str!("../../tests/data/ouster/os0-128-1024x10-legacy.json"),
        include_str!("../../tests/data/ouster/os0-128-1024x10-rng19.json"),
    ]
    .map(|text| Metadata::parse(text).expect("the test metadata parses"))
}
