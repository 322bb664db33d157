"""Hardware adapter: rotating-field generation, coil drivers, cameras and the real-time loop.

Abstraction: handles (plain Python objects, never traced) around the rig of the paper —
an inverted microscope with a CMOS camera, a three-axis Helmholtz coil driven by servo
amplifiers whose analog inputs are set by a microcontroller/DAQ board, and a PC. The
loop is ``frame → detect → observation (µm) → tick → field → coil currents → driver``;
``tick`` is any callable with the NumPy signature of :data:`Tick`; :func:`make_tick`
builds it from the controller step compiled ahead of time. Only the tick uses jax.

Modules, one concern each (every public name is re-exported here):

  field     FieldConfig, FieldGenerator: command u → B(t) (paper eq. 1) → coil currents;
            FieldStreamer (the field sampled into a driver at a fixed rate)
  drivers   FieldDriver protocol, SimulatedDriver, WaveformRecorder, read_waveform
  serial    the board's frame protocol (crc16, encode_frame, FrameParser), SerialDriver
  cameras   Camera protocol, OpenCVCamera, SimulatedCamera, FrameClock (a simulated clock)
  files     StartupError, calibration files, check_files, check_model
  log       FrameLog (JSON lines), read_log, log_to_arrays, log_to_dataset
  tick      ControllerTick / make_tick with the named buffer Layout of the compiled step
  safety    the safety rule's faults and windows (FAULTS, Fault), LoopConfig
  loop      RealTimeLoop (enforces the rule), LoopSummary
  inject    fault injection on the simulated rig (Injection, FaultInjector, FaultyCamera)
  replay    replay of a recorded video and log
  sim_rig   SimRig: the full simulator plant behind a rendered camera and driver

Units: µm, s, mT, A, rad/s; pixel coordinates as in :mod:`jaxpush.vision`.
"""

from jaxpush.hardware.cameras import Camera, FrameClock, OpenCVCamera, SimulatedCamera
from jaxpush.hardware.drivers import FieldDriver, SimulatedDriver, WaveformRecorder, read_waveform
from jaxpush.hardware.field import FieldConfig, FieldGenerator, FieldStreamer
from jaxpush.hardware.files import (
    StartupError,
    check_files,
    check_model,
    load_calibration,
    save_calibration,
)
from jaxpush.hardware.inject import INJECTABLE, FaultInjector, FaultyCamera, Injection
from jaxpush.hardware.log import FrameLog, LogContents, log_to_arrays, log_to_dataset, read_log
from jaxpush.hardware.loop import LoopSummary, RealTimeLoop
from jaxpush.hardware.replay import ReplayResult, replay
from jaxpush.hardware.safety import FAULTS, MAX_WINDOW_S, Fault, LoopConfig
from jaxpush.hardware.serial import (
    FrameParser,
    LinkError,
    SerialConfig,
    SerialDriver,
    crc16,
    encode_frame,
)
from jaxpush.hardware.sim_rig import RigConfig, RigPlant, RigTruth, SimRig, prepare_plant
from jaxpush.hardware.tick import (
    SEQUENTIAL_BUFFER_BYTES,
    ControllerTick,
    Layout,
    QPStage,
    Tick,
    TickCarry,
    TickInfo,
    TickInput,
    info_numbers,
    make_tick,
)

__all__ = [
    "FAULTS",
    "INJECTABLE",
    "MAX_WINDOW_S",
    "Camera",
    "ControllerTick",
    "Fault",
    "FaultInjector",
    "FaultyCamera",
    "FieldConfig",
    "FieldDriver",
    "FieldGenerator",
    "FieldStreamer",
    "FrameClock",
    "FrameLog",
    "FrameParser",
    "Layout",
    "Injection",
    "LinkError",
    "LogContents",
    "LoopConfig",
    "LoopSummary",
    "OpenCVCamera",
    "QPStage",
    "SEQUENTIAL_BUFFER_BYTES",
    "RealTimeLoop",
    "ReplayResult",
    "RigConfig",
    "RigPlant",
    "RigTruth",
    "SerialConfig",
    "SerialDriver",
    "SimRig",
    "SimulatedCamera",
    "SimulatedDriver",
    "StartupError",
    "Tick",
    "TickCarry",
    "TickInfo",
    "TickInput",
    "WaveformRecorder",
    "check_files",
    "check_model",
    "crc16",
    "encode_frame",
    "info_numbers",
    "load_calibration",
    "log_to_arrays",
    "log_to_dataset",
    "make_tick",
    "prepare_plant",
    "read_log",
    "read_waveform",
    "replay",
    "save_calibration",
]
