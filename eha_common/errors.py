"""The one exception tree of the project (firmware_py raises nothing: a fault is a fault code;
firmware_c's binding, standard library only, raises LibraryMissingError, which the sessions turn
into FirmwareBuildError).

    EhaError                          root: every error the project raises on purpose
    +-- InputError                    bad input from outside (file, field, frame, flag): exit 2
    |   +-- ParameterError            plant_sim.params: a parameter file or value
    |   +-- RoadError                 plant_sim.road
    |   +-- CalibrationError          plant_sim.sensors
    |   +-- PlantInputError           plant_sim.plant
    |   +-- BatchInputError           plant_sim.batch
    |   +-- SimulationDivergedError   a simulation whose motion ran away (old name SimulationDiverged)
    |   +-- FrameError                hil.wire.codec: UnknownFrameError, FrameLengthError,
    |   |                             FrameCrcError, SignalRangeError
    |   +-- LogFormatError            hil.wire.log
    |   +-- FaultSpecError            hil.wire.protocol
    |   +-- BenchArgumentError        hil.wire.protocol
    |   +-- FmuError                  hil.plant.fmu_map: a plant FMU or its mapping file (docs/fmi.md)
    |   |   +-- FmuRunError           hil.plant.fmu: a call of the plant FMU failed
    |   +-- DriveModeSpecError        hil.wire.protocol: a --drive-mode schedule
    |   +-- TransportConfigError      hil.transport.base
    |   +-- RtConfigError             hil.host.rtsched
    |   +-- DbcMismatchError          hil.controller.session: the plant speaks another DBC
    |   +-- FirmwareBuildError        hil.controller.session: a firmware build that cannot run here
    |   +-- PilError                  hil.controller.pil: the Cortex-M4F image or QEMU cannot run here
    |   +-- LiveAddressError          hil.live.address: a --live address refused or that cannot be served
    |   +-- XcpAddressError           hil.xcp.cli: a --xcp address or --xcp-wait refused, or no listening there
    |   +-- DesignFileError, VectorFormatError, RigConfigError, DemoInputError,
    |       ForceTestFormatError, LogConversionError, ExecutorError,
    |       ReadingError, BenchReadingError, DiscrepancyInputError,
    |       Mf4FormatError, A2lOptionError                           (tools)
    |   +-- TuneInputError            tools.tune.study: a tuning-study request that cannot be run
    |   +-- CampaignFileError         tools.campaign.spec: a campaign file key that cannot be run
    |   +-- CosimError                tools.fmi.cosim: a firmware FMU that cannot be run or a call that failed
    |   +-- CampaignResumeError       tools.campaign.results: an --out of another campaign file
    +-- TransportError                a link failed (device, peer, plant process)
    |   +-- TransportClosedError      the peer closed the link
    |   +-- PlantProcessError         hil.controller.spawn
    |   +-- SessionError              hil.controller.session
    |   +-- PilLinkError              hil.controller.pil: the emulated MCU stopped answering
    |   +-- BenchSessionError         hil.controller.bench_session
    |   +-- LiveServerError           hil.live.server: the live-view server process did not come up
    +-- ScenarioStoppedError          tools.campaign.scenario: a stop request ended a scenario (not an
                                      input or a link error; the campaign records nothing for it)

The `eha` command line turns any InputError into a one-line message and exit code 2. Bugs are
not EhaError and still surface as tracebacks. tests/test_structure.py checks that this drawing
and the classes agree.
"""


class EhaError(Exception):
    """Root of every error the project raises on purpose."""


class InputError(EhaError):
    """Bad input from outside the program. The message names the file/field/frame and what
    was expected."""


class ParameterError(InputError):
    """A parameter file or parameter value is invalid."""


class SimulationDivergedError(InputError):
    """A simulation's motion ran away (the parameters or the step make it unstable). An input
    error: the parameters that were given cannot be simulated."""


class TransportError(EhaError):
    """Root of transport failures (link down, device error, plant process gone)."""


class TransportClosedError(TransportError):
    """The peer closed the link."""
