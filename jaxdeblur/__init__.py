"""jaxdeblur: event-based motion deblurring.

Events recorded during a frame's exposure give the image motion (contrast maximisation, vmapped
over windows of the exposure); the motion gives the blur kernel; non-blind deconvolution removes
the blur. Conventions and interface: docs/contract.md.
"""

from ._errors import InputError as InputError, NotAvailableError as NotAvailableError
from ._events import Events as Events, UnsortedEventsWarning as UnsortedEventsWarning

# --- io (io.py) ---
from .io import (
    Frame as Frame,
    Frames as Frames,
    ImageInfo as ImageInfo,
    atomic_write as atomic_write,
    read_events as read_events,
    read_frames as read_frames,
    read_image as read_image,
    read_recording as read_recording,
    stored_sensor_size as stored_sensor_size,
    stored_time_unit as stored_time_unit,
    iter_events as iter_events,
    open_trigger_recording as open_trigger_recording,
    read_triggers as read_triggers,
    write_events as write_events,
    write_image as write_image,
)
from ._calibration import CameraCalibration as CameraCalibration, read_calibration as read_calibration
from ._recording import Recording as Recording, RecordingFrame as RecordingFrame, RecordingWriter as RecordingWriter
from ._recording import Aedat4RecordingWriter as Aedat4RecordingWriter
from ._recording import open_recording as open_recording, write_recording as write_recording
# --- simulator (_simulate.py) ---
from ._simulate import Simulation as Simulation, simulate as simulate, write_simulation as write_simulation
from ._simulate import SimulatedSequence as SimulatedSequence, simulate_sequence as simulate_sequence
from ._simulate_rotation import RotationSimulation as RotationSimulation, simulate_rotation as simulate_rotation
# --- fusion (fusion.py; _interframe.py, _align.py) ---
from .fusion import FusionConfig as FusionConfig, FusionResult as FusionResult, fuse as fuse
from .fusion import interframe_shift as interframe_shift
# --- metrics (_metrics.py) ---
from ._edges import event_edge_map as event_edge_map
from ._aps import ApsNoise as ApsNoise, estimate_column_offsets as estimate_column_offsets
from ._aps import remove_column_offsets as remove_column_offsets
from ._metrics import edge_agreement as edge_agreement, kernel_ncc as kernel_ncc, psnr as psnr, ssim as ssim
# --- kernel estimation (_estimate.py, _contrast.py, _trajectory.py, _kernel.py) ---
from ._estimate import (
    KernelConfig as KernelConfig,
    KernelEstimate as KernelEstimate,
    WindowResult as WindowResult,
    estimate_kernel as estimate_kernel,
)
from ._kernel import rasterise_kernel as rasterise_kernel
# --- motion models and kernel fields (_motion.py, _field.py, _deconv/_field.py) ---
from ._motion import AbstractMotionModel as AbstractMotionModel, Affine as Affine
from ._motion import Rotation as Rotation, Translation as Translation
from ._field import KernelField as KernelField
from ._deconv._field import deconvolve_field as deconvolve_field
# --- the pure core (jit, vmap, grad): padded windows in, displacements and the kernel out ---
from ._windows import WindowInfo as WindowInfo, Windows as Windows, make_windows as make_windows
from ._estimate import WindowSolution as WindowSolution, estimate_windows as estimate_windows
from ._kernel import kernel_from_displacements as kernel_from_displacements
# --- compilation: compiler options per backend, persistent cache (_compile.py) ---
from ._compile import compiler_options as compiler_options
from ._compile import enable_compilation_cache as enable_compilation_cache
# --- per-frame status of results, reports and tables (_status.py) ---
from ._status import FrameStatus as FrameStatus
# --- deconvolution (_deconv/) ---
from ._deconv import (
    AbstractDeconvolver as AbstractDeconvolver,
    Cho as Cho,
    ChoConfig as ChoConfig,
    HyperLaplacian as HyperLaplacian,
    HyperLaplacianConfig as HyperLaplacianConfig,
    RichardsonLucy as RichardsonLucy,
    RichardsonLucyConfig as RichardsonLucyConfig,
    Wiener as Wiener,
    WienerConfig as WienerConfig,
    deconvolve as deconvolve,
    estimate_noise as estimate_noise,
)
# --- pipeline (pipeline.py) ---
from .pipeline import (
    DeblurConfig as DeblurConfig,
    DeblurResult as DeblurResult,
    deblur as deblur,
    deblur_batch as deblur_batch,
    deblur_recording as deblur_recording,
)
# --- many frames: batches sharded over devices (_batch.py), Dask clusters (cluster.py) ---
from ._batch import (
    deconvolve_batch as deconvolve_batch,
    estimate_kernels as estimate_kernels,
)
from .cluster import deblur_recordings as deblur_recordings

__version__ = "0.1.0"
