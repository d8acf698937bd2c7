"""Message identifiers of the legacy Xsens MT / Xbus Master protocol (reference §2).

The catalogue is data: ``protocol/xbus-messages.json`` (id, name, aliases, ack, direction, scope,
payload, sources) is what a C++ or Rust peer reads. This enum is spelled out in Python so that
``MID.GoToConfig`` is visible to editors and type checkers, and ``tests/test_xbus_mid.py`` checks
it against the JSON entry by entry (this package does no I/O, so it does not read the file).

Req and Set share a MID (the request is empty, the set carries the value): the Set names are
enum aliases. Some MIDs mean different things on an Xbus Master and on an MT (0x82 XM error
mode / MT heading, 0x84, 0x88/0x89): the BID decides; both names are aliases of one value.
"""

from __future__ import annotations

from enum import IntEnum


class MID(IntEnum):
    """Every message id of the catalogue; ``MID(x).name`` is the canonical (first) name."""

    ReqDID = 0x00
    DeviceID = 0x01
    ReqDIDAck = 0x01
    InitBus = 0x02
    InitMT = 0x02
    InitBusResults = 0x03
    InitBusAck = 0x03
    ReqPeriod = 0x04
    SetPeriod = 0x04
    ReqPeriodAck = 0x05
    SetPeriodAck = 0x05
    SetBID = 0x06
    AutoStart = 0x06
    SetBIDAck = 0x07
    AutoStartAck = 0x07
    ReqBusPower = 0x08
    SetBusPower = 0x08
    BusPower = 0x08
    BusPwrOff = 0x08
    ReqBusPowerAck = 0x09
    SetBusPowerAck = 0x09
    BusPowerAck = 0x09
    ReqDataLength = 0x0A
    DataLength = 0x0B
    ReqDataLengthAck = 0x0B
    ReqConfiguration = 0x0C
    Configuration = 0x0D
    ReqConfigurationAck = 0x0D
    RestoreFactoryDef = 0x0E
    RestoreFactoryDefAck = 0x0F
    GoToMeasurement = 0x10
    GoToMeasurementAck = 0x11
    ReqFWRev = 0x12
    FirmwareRev = 0x13
    ReqFWRevAck = 0x13
    ReqBTDisable = 0x14
    DisableBT = 0x14
    SetBTDisable = 0x14
    ReqBTDisableAck = 0x15
    DisableBTAck = 0x15
    SetBTDisableAck = 0x15
    ReqOpMode = 0x16
    SetOpMode = 0x16
    ReqOpModeAck = 0x17
    SetOpModeAck = 0x17
    ReqBaudrate = 0x18
    SetBaudrate = 0x18
    ReqBaudrateAck = 0x19
    SetBaudrateAck = 0x19
    ReqSyncMode = 0x1A
    SetSyncMode = 0x1A
    ReqSyncModeAck = 0x1B
    SetSyncModeAck = 0x1B
    ReqProductCode = 0x1C
    ProductCode = 0x1D
    ReqProductCodeAck = 0x1D
    GoToConfig = 0x30
    GoToConfigAck = 0x31
    MTData = 0x32
    BusData = 0x32
    XMData = 0x32
    ReqData = 0x34
    ReqDataAck = 0x35
    MTData2 = 0x36
    WakeUp = 0x3E
    WakeUpAck = 0x3F
    Reset = 0x40
    ResetAck = 0x41
    Error = 0x42
    XMPowerOff = 0x44
    XMPowerOffAck = 0x45
    ReqXMErrorMode = 0x82
    SetXMErrorMode = 0x82
    ReqHeading = 0x82
    SetHeading = 0x82
    ReqXMErrorModeAck = 0x83
    SetXMErrorModeAck = 0x83
    ReqHeadingAck = 0x83
    SetHeadingAck = 0x83
    ReqBufferSize = 0x84
    SetBufferSize = 0x84
    ReqLocationID = 0x84
    SetLocationID = 0x84
    ReqBufferSizeAck = 0x85
    SetBufferSizeAck = 0x85
    ReqLocationIDAck = 0x85
    SetLocationIDAck = 0x85
    ReqExtOutputMode = 0x86
    SetExtOutputMode = 0x86
    ReqExtOutputModeAck = 0x87
    SetExtOutputModeAck = 0x87
    ReqBatLevel = 0x88
    ReqInitTrackMode = 0x88
    SetInitTrackMode = 0x88
    BatLevel = 0x89
    ReqInitTrackModeAck = 0x89
    SetInitTrackModeAck = 0x89
    ReqEMTS = 0x90
    EMTSData = 0x91
    ReqEMTSAck = 0x91
    ReqFilterSettings = 0xA0
    SetFilterSettings = 0xA0
    ReqFilterSettingsAck = 0xA1
    SetFilterSettingsAck = 0xA1
    ReqAMD = 0xA2
    SetAMD = 0xA2
    ReqAMDAck = 0xA3
    SetAMDAck = 0xA3
    ResetOrientation = 0xA4
    ResetOrientationAck = 0xA5
    ReqOutputMode = 0xD0
    SetOutputMode = 0xD0
    ReqOutputModeAck = 0xD1
    SetOutputModeAck = 0xD1
    ReqOutputSettings = 0xD2
    SetOutputSettings = 0xD2
    ReqOutputSettingsAck = 0xD3
    SetOutputSettingsAck = 0xD3
    ReqOutputSkipFactor = 0xD4
    SetOutputSkipFactor = 0xD4
    ReqOutputSkipFactorAck = 0xD5
    SetOutputSkipFactorAck = 0xD5
    ReqSyncInSettings = 0xD6
    SetSyncInSettings = 0xD6
    ReqSyncInSettingsAck = 0xD7
    SetSyncInSettingsAck = 0xD7
    ReqSyncOutSettings = 0xD8
    SetSyncOutSettings = 0xD8
    ReqSyncOutSettingsAck = 0xD9
    SetSyncOutSettingsAck = 0xD9
    ReqErrorMode = 0xDA
    SetErrorMode = 0xDA
    ReqErrorModeAck = 0xDB
    SetErrorModeAck = 0xDB
    ReqTransmitDelay = 0xDC
    SetTransmitDelay = 0xDC
    ReqTransmitDelayAck = 0xDD
    SetTransmitDelayAck = 0xDD
    ReqObjectAlignment = 0xE0
    SetObjectAlignment = 0xE0
    ReqObjectAlignmentAck = 0xE1
    SetObjectAlignmentAck = 0xE1


#: The reply MID of each request/command (``mid + 1`` in this protocol; Error 0x42 may come instead).
ACK: dict[MID, MID] = {
    MID.ReqDID: MID.DeviceID,
    MID.InitBus: MID.InitBusResults,
    MID.ReqPeriod: MID.ReqPeriodAck,
    MID.SetBID: MID.SetBIDAck,
    MID.ReqBusPower: MID.ReqBusPowerAck,
    MID.ReqDataLength: MID.DataLength,
    MID.ReqConfiguration: MID.Configuration,
    MID.RestoreFactoryDef: MID.RestoreFactoryDefAck,
    MID.GoToMeasurement: MID.GoToMeasurementAck,
    MID.ReqFWRev: MID.FirmwareRev,
    MID.ReqBTDisable: MID.ReqBTDisableAck,
    MID.ReqOpMode: MID.ReqOpModeAck,
    MID.ReqBaudrate: MID.ReqBaudrateAck,
    MID.ReqSyncMode: MID.ReqSyncModeAck,
    MID.ReqProductCode: MID.ProductCode,
    MID.GoToConfig: MID.GoToConfigAck,
    MID.ReqData: MID.ReqDataAck,
    MID.WakeUp: MID.WakeUpAck,
    MID.Reset: MID.ResetAck,
    MID.XMPowerOff: MID.XMPowerOffAck,
    MID.ReqXMErrorMode: MID.ReqXMErrorModeAck,
    MID.ReqBufferSize: MID.ReqBufferSizeAck,
    MID.ReqExtOutputMode: MID.ReqExtOutputModeAck,
    MID.ReqBatLevel: MID.BatLevel,
    MID.ReqEMTS: MID.EMTSData,
    MID.ReqFilterSettings: MID.ReqFilterSettingsAck,
    MID.ReqAMD: MID.ReqAMDAck,
    MID.ResetOrientation: MID.ResetOrientationAck,
    MID.ReqOutputMode: MID.ReqOutputModeAck,
    MID.ReqOutputSettings: MID.ReqOutputSettingsAck,
    MID.ReqOutputSkipFactor: MID.ReqOutputSkipFactorAck,
    MID.ReqSyncInSettings: MID.ReqSyncInSettingsAck,
    MID.ReqSyncOutSettings: MID.ReqSyncOutSettingsAck,
    MID.ReqErrorMode: MID.ReqErrorModeAck,
    MID.ReqTransmitDelay: MID.ReqTransmitDelayAck,
    MID.ReqObjectAlignment: MID.ReqObjectAlignmentAck,
}

#: MIDs a host sends (the rest are device-to-host).
HOST_TO_DEVICE: frozenset[MID] = frozenset(
    {
        MID.ReqDID,
        MID.InitBus,
        MID.ReqPeriod,
        MID.SetBID,
        MID.ReqBusPower,
        MID.ReqDataLength,
        MID.ReqConfiguration,
        MID.RestoreFactoryDef,
        MID.GoToMeasurement,
        MID.ReqFWRev,
        MID.ReqBTDisable,
        MID.ReqOpMode,
        MID.ReqBaudrate,
        MID.ReqSyncMode,
        MID.ReqProductCode,
        MID.GoToConfig,
        MID.ReqData,
        MID.WakeUpAck,
        MID.Reset,
        MID.XMPowerOff,
        MID.ReqXMErrorMode,
        MID.ReqBufferSize,
        MID.ReqExtOutputMode,
        MID.ReqBatLevel,
        MID.ReqEMTS,
        MID.ReqFilterSettings,
        MID.ReqAMD,
        MID.ResetOrientation,
        MID.ReqOutputMode,
        MID.ReqOutputSettings,
        MID.ReqOutputSkipFactor,
        MID.ReqSyncInSettings,
        MID.ReqSyncOutSettings,
        MID.ReqErrorMode,
        MID.ReqTransmitDelay,
        MID.ReqObjectAlignment,
    }
)


def mid_name(mid: int) -> str:
    """Canonical name of ``mid``, or ``Unknown_0xNN`` for ids outside the catalogue (MTw-only ones)."""
    try:
        return MID(mid).name
    except ValueError:
        return f"Unknown_0x{mid:02X}"
