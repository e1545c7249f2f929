"""The live system of Fig. 1 of paper 1: tracker in, drives out, VR out, safety, logging."""
