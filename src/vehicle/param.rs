//! Parameters: read the whole table, get and set one (verified by the
//! vehicle's echo), with the wire encoding of the vehicle's firmware (PX4
//! sends integers bytewise, ArduPilot casts them).
//!
//! Baselines (`firmware-config/`) are compared and applied by the
//! `twinspect params` commands on top of these calls.

use mavlink::dialects::ardupilotmega::MavParamType;

use super::{Vehicle, VehicleError};
use crate::link::param::{
    Param, ParamEncoding, ParamId, ParamList, ParamListConfig, ParamRead, ParamRetry, ParamSet, ParamTable, ParamValue,
};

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
