//! Parameters: read the whole table, get and set one (verified by the
//! vehicle's echo), with the wire encoding of the vehicle's firmware (PX4
//! sends integers bytewise, ArduPilot casts them).
//!
//! Baselines (`firmware-config/`): [`Vehicle::diff_baseline`] compares the
//! vehicle with one, [`Vehicle::apply_baseline`] sets every differing
//! parameter (each verified by its echo) and checks again — what `twinspect
//! params` and the onboard agent's preflight use.

use std::collections::BTreeMap;

use mavlink::dialects::ardupilotmega::MavParamType;

use super::{Vehicle, VehicleError};
use crate::link::modes::Firmware;
use crate::link::param::{
    Param, ParamEncoding, ParamId, ParamList, ParamListConfig, ParamRead, ParamRetry, ParamSet, ParamTable, ParamValue,
    is_integer,
};
use crate::link::param_file::{self, Flavour, ParamDiff, ParamFile};

impl Vehicle {
    /// How this vehicle encodes parameter values.
    pub fn param_encoding(&self) -> ParamEncoding {
        ParamEncoding::for_firmware(self.firmware())
    }

    /// Reads every parameter (gaps re-read by index).
    pub async fn params(&self) -> Result<ParamTable, VehicleError> {
        let engine = ParamList::new(self.target(), self.param_encoding(), ParamListConfig::default());
        Ok(self.link().run(engine).await?)
    }

    /// Reads one parameter by name.
    pub async fn param(&self, name: &str) -> Result<Param, VehicleError> {
        let engine = ParamRead::new(
            self.target(),
            ParamId::Name(name.to_string()),
            self.param_encoding(),
            ParamRetry::default(),
        )?;
        Ok(self.link().run(engine).await?)
    }

    /// Sets one parameter of a known type and returns the vehicle's echo.
    pub async fn set_param(
        &self,
        name: &str,
        value: ParamValue,
        param_type: MavParamType,
    ) -> Result<Param, VehicleError> {
        let engine =
            ParamSet::new(self.target(), name, value, param_type, self.param_encoding(), ParamRetry::default())?;
        Ok(self.link().run(engine).await?)
    }
}

impl Vehicle {
    fn check_baseline_flavour(&self, baseline: &ParamFile) -> Result<(), VehicleError> {
        let matches = matches!(
            (baseline.flavour, self.firmware()),
            (Flavour::Px4, Firmware::Px4) | (Flavour::ArduPilot, Firmware::ArduPilot)
        );
        if matches {
            Ok(())
        } else {
            Err(VehicleError::Unsupported(format!(
                "the baseline is for {:?} but the vehicle runs {:?}",
                baseline.flavour,
                self.firmware()
            )))
        }
    }

    /// The baseline's parameters that the vehicle does not hold as the
    /// baseline says (missing ones included), with the vehicle's table.
    pub async fn diff_baseline(&self, baseline: &ParamFile) -> Result<(Vec<ParamDiff>, ParamTable), VehicleError> {
        self.check_baseline_flavour(baseline)?;
        let table = self.params().await?;
        let values: BTreeMap<String, f64> = table.params.iter().map(|(n, p)| (n.clone(), p.value.as_f64())).collect();
        Ok((param_file::diff(baseline, &values), table))
    }

    /// Sets every parameter that differs from the baseline, each with the
    /// vehicle's own type and verified by its echo, then reads the table
    /// again; returns what was set. Nothing is set when the vehicle lacks a
    /// parameter the baseline names.
    pub async fn apply_baseline(&self, baseline: &ParamFile) -> Result<Vec<ParamDiff>, VehicleError> {
        let (diffs, table) = self.diff_baseline(baseline).await?;
        if let Some(missing) = diffs.iter().find(|d| d.is_missing()) {
            return Err(VehicleError::Verify(format!(
                "line {}: the vehicle has no parameter {}; nothing was changed",
                missing.line, missing.name
            )));
        }
        for d in &diffs {
            let Some(current) = table.params.get(&d.name) else { continue };
            let value = if is_integer(current.param_type) {
                ParamValue::Int(d.expected.round() as i64)
            } else {
                ParamValue::Real(d.expected as f32)
            };
            self.set_param(&d.name, value, current.param_type).await?;
        }
        let (left, _) = self.diff_baseline(baseline).await?;
        if let Some(first) = left.first() {
            return Err(VehicleError::Verify(format!(
                "{} parameter(s) still differ after applying the baseline, first {} (line {})",
                left.len(),
                first.name,
                first.line
            )));
        }
        Ok(diffs)
    }
}
