"""The flight log: its format (MCAP records), the recorder that writes it off the loop's
thread, the reader, and Foxglove's schemas for the channels tools can plot.
"""
