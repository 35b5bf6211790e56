//! Any byte pattern of any payload is logged and read back without a panic: the log's
//! framing does not depend on the values being sane, and neither does its MCAP view
//! (far-future ticks, NaN angles, wrong cable counts).

use cdhrm_runlog::log::{parse, Header, Record, RecordOf, Writer};
use cdhrm_runlog::mcap::McapLog;
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Config, Health, PlainData, PoseEstimate, SensorFeedback, ServoStatus, SimTruth,
    TaskSetpoint, TipMeasurement,
};
use proptest::prelude::*;

fn bytes(len: usize) -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(any::<u8>(), len)
}

fn records(b: &[Vec<u8>]) -> Vec<Record> {
    vec![
        RecordOf::from(&SensorFeedback::from_bytes(&b[0]).unwrap()).into_owned(),
        RecordOf::from(&SimTruth::from_bytes(&b[1]).unwrap()).into_owned(),
        RecordOf::from(&ActuatorCommand::from_bytes(&b[2]).unwrap()).into_owned(),
        RecordOf::from(&ServoStatus::from_bytes(&b[3]).unwrap()).into_owned(),
        RecordOf::from(&TaskSetpoint::from_bytes(&b[4]).unwrap()).into_owned(),
        RecordOf::from(&CableSetpoint::from_bytes(&b[5]).unwrap()).into_owned(),
        RecordOf::from(&PoseEstimate::from_bytes(&b[6]).unwrap()).into_owned(),
        RecordOf::from(&Health::from_bytes(&b[7]).unwrap()).into_owned(),
        RecordOf::from(&TipMeasurement::from_bytes(&b[8]).unwrap()).into_owned(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn every_payload_is_logged_and_read_back(
        b in (
            bytes(std::mem::size_of::<SensorFeedback>()), bytes(std::mem::size_of::<SimTruth>()),
            bytes(std::mem::size_of::<ActuatorCommand>()), bytes(std::mem::size_of::<ServoStatus>()),
            bytes(std::mem::size_of::<TaskSetpoint>()), bytes(std::mem::size_of::<CableSetpoint>()),
            bytes(std::mem::size_of::<PoseEstimate>()), bytes(std::mem::size_of::<Health>()),
            bytes(std::mem::size_of::<TipMeasurement>()),
        )
    ) {
        let b = [b.0, b.1, b.2, b.3, b.4, b.5, b.6, b.7, b.8];
        let header = Header {
            software_version: "test".into(),
            format_version: cdhrm_runlog::log::FORMAT_VERSION,
            domain: "d".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: Config::default().to_toml_string(),
        };
        let mut w = Writer::new(Vec::new(), &header).unwrap();
        let written = records(&b);
        for r in &written {
            w.record(r).unwrap();
        }
        w.flush().unwrap();
        let log = parse(&w.into_inner()).unwrap();
        prop_assert!(log.torn.is_none());
        prop_assert_eq!(log.records.len(), written.len());

        let mut view = McapLog::new(std::io::Cursor::new(Vec::new()), &header, &Config::default()).unwrap();
        for r in &written {
            view.record(r).unwrap();
        }
        view.finish().unwrap();
    }
}
