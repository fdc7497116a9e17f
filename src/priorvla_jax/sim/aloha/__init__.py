"""Simulated bimanual ALOHA (gym-aloha's TransferCube and Insertion, and TransferCube mirrored): the env, Easy
and Hard scenes, scripted experts, demos, expert takeovers and the vision stage's object views."""
