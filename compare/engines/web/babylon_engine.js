// Babylon.js (9.28, pinned in package.json) as an envmap-compare engine: window.envmapRender(job).
//
// job as web/three_engine.js's; job.technique: "background" | "pbr" | "local" | "refraction";
// job.box: {kind, center, half_size}. A right-handed scene (scene.useRightHandedSystem, glTF's and
// ours), no image processing (no tone mapping, no gamma: linear values), rendered into a float
// RenderTargetTexture the size of the job's image and read back as floats.
import { fetchFloats, postFloats, since, objectOf, glRenderer } from "./common.js";

const B = window.BABYLON;
const canvas = document.createElement("canvas");
canvas.width = canvas.height = 16;
const engine = new B.Engine(canvas, false, { preserveDrawingBuffer: true, antialias: false, stencil: false }, false);
const worlds = new Map();   // scene URL + technique + environment key -> {scene, camera, target, ...}

function cubeTexture(scene, size, floats, mode, mipmaps = true) {
    const n = size * size * 4;
    const faces = [0, 1, 2, 3, 4, 5].map(f => floats.subarray(f * n, (f + 1) * n));
    const cube = new B.RawCubeTexture(scene, faces, size, B.Constants.TEXTUREFORMAT_RGBA,
                                      B.Constants.TEXTURETYPE_FLOAT, mipmaps, false,
                                      mipmaps ? B.Constants.TEXTURE_TRILINEAR_SAMPLINGMODE
                                              : B.Constants.TEXTURE_BILINEAR_SAMPLINGMODE);
    cube.gammaSpace = false;
    cube.coordinatesMode = mode;
    return cube;
}

async function world(job) {
    const key = `${job.scene} ${job.technique} ${job.environment.key}`;
    if (worlds.has(key)) return worlds.get(key);
    const scene = new B.Scene(engine);
    scene.useRightHandedSystem = true;
    // linear output: image processing "by a post process" that never runs (so no tone mapping, no
    // gamma in the materials), and no clamp of the final colour at 30
    const processing = scene.imageProcessingConfiguration;
    processing.applyByPostProcess = true;
    processing.skipFinalColorClamp = true;
    processing.toneMappingEnabled = false;
    processing.exposure = 1;
    processing.contrast = 1;
    scene.clearColor = new B.Color4(0, 0, 0, 1);
    scene.skipFrustumClipping = true;
    const floats = await fetchFloats(job.environment.url);
    const size = job.environment.size;
    const env = cubeTexture(scene, size, floats, B.Texture.CUBIC_MODE);
    if (job.technique === "local" && job.box.kind === "box") {
        env.boundingBoxPosition = B.Vector3.FromArray(job.box.center);
        const edge = 2 * job.box.half_size;
        env.boundingBoxSize = new B.Vector3(edge, edge, edge);
    }
    if (job.technique !== "background") {
        try {
            await new B.HDRFiltering(engine, { quality: B.Constants.TEXTURE_FILTERING_QUALITY_HIGH }).prefilter(env);
        } catch (error) {
            console.warn(`HDRFiltering failed (${error}); the mip chain stands in`);
        }
    }
    scene.environmentTexture = env;
    // the background at infinity: a skybox (inside a box room, the exported walls hide it)
    const sky = B.MeshBuilder.CreateBox("envmap_skybox", { size: job.camera.far, sideOrientation: B.Mesh.BACKSIDE }, scene);
    const skyMaterial = new B.StandardMaterial("envmap_skybox", scene);
    skyMaterial.backFaceCulling = false;
    skyMaterial.disableLighting = true;
    skyMaterial.diffuseColor = new B.Color3(0, 0, 0);
    skyMaterial.specularColor = new B.Color3(0, 0, 0);
    skyMaterial.reflectionTexture = cubeTexture(scene, size, floats, B.Texture.SKYBOX_MODE, false);
    sky.material = skyMaterial;
    sky.infiniteDistance = true;
    if (job.scene) {
        const slash = job.scene.lastIndexOf("/");
        const loaded = await B.SceneLoader.ImportMeshAsync("", job.scene.slice(0, slash + 1), job.scene.slice(slash + 1), scene);
        for (const mesh of loaded.meshes) setMaterial(mesh, job, scene, env, floats, size);
    }
    const camera = new B.FreeCamera("envmap_camera", B.Vector3.Zero(), scene);
    const target = new B.RenderTargetTexture("envmap_target", { width: job.width, height: job.height }, scene,
                                             false, true, B.Constants.TEXTURETYPE_FLOAT, false,
                                             B.Constants.TEXTURE_NEAREST_SAMPLINGMODE);
    target.renderList = null;        // every mesh
    target.activeCamera = camera;
    target.clearColor = new B.Color4(0, 0, 0, 1);
    scene.customRenderTargets.push(target);
    scene.activeCamera = camera;
    const out = { scene, camera, target, width: job.width, height: job.height, fresh: true };
    worlds.set(key, out);
    return out;
}

// Our materials as the techniques take them; other meshes keep the glTF loader's material (the room's
// unlit walls, textures).
function setMaterial(mesh, job, scene, env, floats, size) {
    const name = objectOf(mesh, job.materials);
    if (name === null) return;
    const m = job.materials[name];
    if (m.kind === "mirror" && (job.technique === "pbr" || job.technique === "local")) {
        const material = new B.PBRMaterial(`${name}:mirror`, scene);
        material.metallic = 1;
        material.roughness = m.roughness;
        material.albedoColor = new B.Color3(1, 1, 1);
        material.reflectionTexture = env;
        material.enableSpecularAntiAliasing = false;
        mesh.material = material;
    } else if (m.kind === "glass" && job.technique === "refraction") {
        const material = new B.PBRMaterial(`${name}:glass`, scene);
        material.metallic = 0;
        material.roughness = 0;
        material.albedoColor = new B.Color3(1, 1, 1);
        material.indexOfRefraction = m.ior;
        material.reflectionTexture = env;
        material.subSurface.isRefractionEnabled = true;
        material.subSurface.refractionIntensity = 1;
        material.subSurface.indexOfRefraction = m.ior;
        material.subSurface.tintColor = new B.Color3(1, 1, 1);
        material.subSurface.refractionTexture = cubeTexture(scene, size, floats, B.Texture.CUBIC_MODE);
        material.enableSpecularAntiAliasing = false;
        mesh.material = material;
    }
}

window.envmapRender = async job => {
    const timing = {};
    let start = performance.now();
    const w = await world(job);
    timing.load_s = since(start);
    start = performance.now();
    const c = job.camera;
    engine.setSize(job.width, job.height);
    w.camera.position = B.Vector3.FromArray(c.origin);
    w.camera.upVector = B.Vector3.FromArray(c.up);
    w.camera.setTarget(B.Vector3.FromArray(c.target));
    w.camera.fov = c.fov_y * Math.PI / 180;
    w.camera.fovMode = B.Camera.FOVMODE_VERTICAL_FIXED;
    w.camera.minZ = c.near;
    w.camera.maxZ = c.far;
    await w.scene.whenReadyAsync();
    for (let k = 0; k < (w.fresh ? 2 : 1); k++) {     // a new scene's first render is not complete
        w.target.resetRefreshCounter();
        w.scene.render();
    }
    w.fresh = false;
    const pixels = await w.target.readPixels(0, 0, null, true);
    timing.render_s = since(start);
    start = performance.now();
    await postFloats(job.readback, new Float32Array(pixels.buffer, pixels.byteOffset, job.width * job.height * 4));
    timing.post_s = since(start);
    return { width: job.width, height: job.height, timing };
};

window.envmapInfo = { renderer: glRenderer(engine._gl), babylon: B.Engine.Version };
window.envmapReady = engine.getCaps().colorBufferFloat ? true
    : "WebGL2 has no EXT_color_buffer_float: no float render target";
