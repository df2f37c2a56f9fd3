"""Design tools: analytic studies of the ATDM's transmission, rolling joints and workspace.

Pure functions on the vehicle description; no simulation. Each module is one study and has a
command under ``atdm-sitl design`` (or ``atdm-sitl workspace``).
"""
