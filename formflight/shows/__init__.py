"""Shows: formations that change in flight.

A show is a sequence of shapes (formation offsets) each drone flies through, with the
slots handed to drones before the flight (the assignment a show's ground station
computes) and the smooth profile that carries every slot from one shape to the next.
This room is plain numpy/scipy: the scenario layer builds a show's plan from it, the
engines and each drone process evaluate a drone's own slot schedule from it.
"""
