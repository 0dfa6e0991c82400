/* bsp_machine.h: mps2-an385 for bsp_gate.c (bsp_gate.h): no clock block, no
 * ack point (the wait point acks); guest time is the instructions. */
