"""jaxdeblur: event-based motion deblurring.

Events recorded during a frame's exposure give the image motion (contrast maximisation, vmapped
over windows of the exposure); the motion gives the blur kernel; non-blind deconvolution removes
the blur. See CONTRACT.md conventions in the README.
"""

from ._errors import InputError as InputError, NotAvailableError as NotAvailableError
from ._events import Events as Events, UnsortedEventsWarning as UnsortedEventsWarning

# --- io (io.py) ---
# --- simulator (_simulate.py) ---
from ._simulate import Simulation as Simulation, simulate as simulate, write_simulation as write_simulation
# --- metrics (_metrics.py) ---
# --- kernel estimation (_estimate.py, _contrast.py, _trajectory.py, _kernel.py) ---
# --- deconvolution (_deconv/) ---
# --- pipeline (pipeline.py) ---

__version__ = "0.1.0"
