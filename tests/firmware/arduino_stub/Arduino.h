/* Just enough of the Arduino core API to compile and link a sketch for a bare Cortex-M in the
 * tests (the real cores cannot be fetched here). Not an emulation: the calls do nothing useful. */
#ifndef ARDUINO_STUB_H
#define ARDUINO_STUB_H

#include <stddef.h>
#include <stdint.h>

#define OUTPUT 1

class HardwareSerial {
public:
    void begin(unsigned long baud);
    int available();
    int read();
    size_t write(const uint8_t *data, size_t n);
};

extern HardwareSerial Serial;

unsigned long millis();
unsigned long micros();
void pinMode(int pin, int mode);
void analogWrite(int pin, int value);

#endif
