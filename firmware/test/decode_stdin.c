/* decode_stdin.c: the frame decoder over stdin, one event a line ("OK <id> <VERB> <argc>
 * <checked>" or "BAD <reason>"), for the differential test against tenslab's Python decoder. */
#include <stdio.h>

#include "frame.h"

int main(void)
{
    static struct frame_dec d;
    struct frame f;
    int c;
    frame_init(&d);
    while ((c = getchar()) != EOF) {
        enum frame_event ev = frame_push(&d, (uint8_t)c, &f);
        if (ev == FRAME_OK) printf("OK %u %s %u %u\n", f.id, f.verb, f.argc, f.checked);
        else if (ev == FRAME_BAD) printf("BAD %s\n", f.reason);
    }
    return 0;
}
