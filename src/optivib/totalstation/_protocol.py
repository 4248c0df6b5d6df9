"""GeoCOM, the protocol a Leica total station speaks: the RPC numbers and return codes optivib uses, and the
unit conversion its angles need.  Shared by the station client and its simulator (the production path does
not import the simulator)."""

from __future__ import annotations

import math

__all__ = ["ARCSEC_RAD", "RPC_NAMES", "RC_NAMES"]

#: one arc second in radians
ARCSEC_RAD = math.pi / (180.0 * 3600.0)

#: the RPCs optivib uses, and the simulator implements (number -> GeoCOM name)
RPC_NAMES: dict[int, str] = {
    0: "COM_NullProc",
    107: "COM_SetDoublePrecision",
    108: "COM_GetDoublePrecision",
    110: "COM_GetSWVersion",
    5003: "CSV_GetInstrumentNo",
    5004: "CSV_GetInstrumentName",
    5034: "CSV_GetSWVersion",
    2003: "TMC_GetAngle1",
    2107: "TMC_GetAngle5",
    2007: "TMC_GetInclineSwitch",
    2008: "TMC_DoMeasure",
    2108: "TMC_GetSimpleMea",
    2117: "TMC_QuickDist",
    2167: "TMC_GetFullMeas",
}
#: return codes: the simulator's own, and the usual TMC ones (the client names them in its errors)
RC_NAMES: dict[int, str] = {
    0: "OK",
    2: "IVPARAM",
    1283: "TMC_NO_FULL_CORRECTION",
    1284: "TMC_ACCURACY_GUARANTEE",
    1285: "TMC_ANGLE_OK",
    1288: "TMC_ANGLE_NO_FULL_CORRECTION",
    1289: "TMC_ANGLE_ACCURACY_GUARANTEE",
    1290: "TMC_ANGLE_ERROR",
    1291: "TMC_DIST_PPM",
    1292: "TMC_DIST_ERROR",
    1293: "TMC_BUSY",
    1294: "TMC_SIGNAL_ERROR",
    3080: "COM_CANT_DECODE_REQ",
    3081: "COM_PROC_UNAVAIL",
}
