() => {
    // A streamed frame reaches the page as a new src on Gradio's <img>, a file the page then fetches
    // (35-45 ms here). Chromium drops a picture still loading when the next src lands: at 30 fps asked
    // Gradio's <img> showed 38-49 of 91 frames, and 1 of 61 with 150 ms added to every fetch. Here every
    // frame is fetched and decoded by an Image of its own, and an <img> beside Gradio's (which is hidden
    // and, being lazy, makes no request of its own) shows the newest frame that is ready: 72-82 of 91, and
    // 34-56 of 61 at 150 ms. No frame is dropped for a later one still in flight; none is shown out of order.
    const SHOWN = 'frame-shown';
    const frames = new WeakMap();  // Gradio's <img> -> {shown: our <img>, asked: frames asked, painted: newest shown}

    const follow = (img) => {
        let frame = frames.get(img);
        if (!frame) {
            const shown = document.createElement('img');
            shown.className = `${img.className} ${SHOWN}`;  // Gradio's own (scoped) classes size it as theirs
            shown.alt = img.alt;
            img.style.setProperty('display', 'none', 'important');  // over Gradio's own display: block
            img.after(shown);
            frame = {shown, asked: 0, painted: 0, src: ''};
            frames.set(img, frame);
        }
        const src = img.getAttribute('src');
        if (!src || src === frame.src) return;
        frame.src = src;
        const order = ++frame.asked, next = new Image();
        next.src = src;
        // once decoded, the image is in the page's list of available images: our <img> shows it at once
        next.decode().then(() => {
            if (order > frame.painted) { frame.painted = order; frame.shown.src = src; }
        }, () => {});  // a frame that failed to load is skipped; the next one follows
    };

    const streamed = (node) => node.tagName === 'IMG' && !node.classList.contains(SHOWN)
        && node.closest('.streamed-frames');
    new MutationObserver((records) => {
        for (const record of records) {
            const nodes = record.type === 'attributes' ? [record.target]
                : [...record.addedNodes].flatMap((n) => n.querySelectorAll ? [n, ...n.querySelectorAll('img')] : []);
            nodes.filter(streamed).forEach(follow);
        }
    }).observe(document.body, {subtree: true, childList: true, attributes: true, attributeFilter: ['src']});
    [...document.querySelectorAll('.streamed-frames img')].filter(streamed).forEach(follow);
}
